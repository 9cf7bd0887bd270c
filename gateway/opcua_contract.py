"""The PLC's OPC-UA contract: namespace, node and method names, argument order.

The one owner of these names: the gateway builds its address space from
them; navigation, the bench and the tests import them instead of copying.
Plain constants (no asyncua import), so importing it costs nothing.

A command is whole or nothing: navigation calls ``Command/SetCommand`` with
(LinearVelocity, AngularVelocity, DrumRequest, Sequence), checked together;
the Command variables only mirror the last accepted command (read-only).
"""

from __future__ import annotations

NAMESPACE_URI = "urn:turner:plc"

# Application instance URIs, as in each certificate's subjectAltName: a client's
# session must announce the one of its certificate.
SERVER_APP_URI = "urn:turner:plc"
CLIENT_APPS: dict[str, str] = {"nav": "urn:turner:nav", "hmi": "urn:turner:hmi"}
PRODUCT_URI = "urn:turner"

TURNER = "Turner"
COMMAND = "Command"
STATUS = "Status"
SET_COMMAND = "SetCommand"

# SetCommand's input arguments, in order: (name, OPC-UA built-in data type).
# The Command object has a read-only variable of each name (the last accepted command).
SET_COMMAND_ARGUMENTS: tuple[tuple[str, str], ...] = (
    ("LinearVelocity", "Double"),
    ("AngularVelocity", "Double"),
    ("DrumRequest", "Boolean"),
    ("Sequence", "UInt64"),
)
COMMAND_VARIABLES: tuple[str, ...] = tuple(name for name, _ in SET_COMMAND_ARGUMENTS)
SEQUENCE_MAX = 2**64 - 1  # UInt64: strictly increasing, no wrap-around (50 Hz for ever)

# Operator methods on the Turner object: action -> browse name (operator role only).
OPERATOR_METHODS: dict[str, str] = {"arm": "Arm", "disable": "Disable", "reset": "ResetFault"}

# Status/<name>: the last mode-machine event and the last refused operator act (e.g.
# "arm refused: ..."), each held until the next one, with the time the PLC emitted it.
LAST_EVENT = "LastEvent"
LAST_EVENT_TIME = "LastEventTime"
LAST_REFUSAL = "LastRefusal"
LAST_REFUSAL_TIME = "LastRefusalTime"

# Status/Authority/<name>: who holds the command authority: the holder's application
# URI (from its certificate), user, session id, grant number (0: none), held or not.
AUTHORITY_FOLDER = "Authority"
AUTHORITY_VARIABLES: tuple[str, ...] = ("Holder", "User", "Session", "Grant", "Held")


# OPC 40001-1 Machinery on OPC 10000-100 DI (gateway/opcua_machinery.py):
# Objects/Machines/<MACHINE>/{Identification, MachineryBuildingBlocks/{MachineryItemState,
# MachineryOperationMode}}, the machine organizing the Turner object.
DI_URI = "http://opcfoundation.org/UA/DI/"
MACHINERY_URI = "http://opcfoundation.org/UA/Machinery/"
MACHINES = "Machines"  # Machinery's entry point under Objects (its namespace)
MACHINE = "CompostTurner"  # the machine's browse name (namespace NAMESPACE_URI)
MACHINE_IDENTIFICATION = "Identification"  # DI's namespace
MACHINE_BUILDING_BLOCKS = "MachineryBuildingBlocks"  # Machinery's namespace
MACHINE_ITEM_STATE = "MachineryItemState"  # Machinery's namespace
MACHINE_OPERATION_MODE = "MachineryOperationMode"  # Machinery's namespace
# Status/<name>: true while the configuration turned a protection off (the PLC
# process also logs a warning at start): the configuration key -> its flag.
CONFIG_WARNING_FLAGS: dict[str, str] = {
    "operator.require_panel_confirmation": "PanelConfirmationOff",
    "guard.enabled": "ProtectiveFieldOff",
}


# Turner/Job: the operator's job (not a safety function: nothing in it moves the PLC past
# its own checks; starting to move is still the operator's Arm, with the panel's
# confirmation where the site asks for it). The HMI (operator role, its own certificate)
# asks; navigation (navigation role) answers with its plan and its progress; everyone
# reads the variables. Every argument and every variable is one JSON object (String).
JOB = "Job"
# operator methods: action -> browse name. PlanJob(Windrows: String "2,4") -> (JobId),
# StartJob(JobId), StopJob(JobId), SubmitReport(Report: String JSON, the job report).
JOB_OPERATOR_METHODS: dict[str, str] = {
    "plan": "PlanJob",
    "start": "StartJob",
    "stop": "StopJob",
    "report": "SubmitReport",
}
# navigation methods: PublishPlan(JobId, Plan JSON), PublishProgress(JobId, Progress JSON),
# PublishWindrows(JobId "", Windrows JSON: the map's windrows, once per connection)
JOB_NAVIGATION_METHODS: dict[str, str] = {
    "plan": "PublishPlan",
    "progress": "PublishProgress",
    "windrows": "PublishWindrows",
}
# Job/<name>, read-only String JSON: the operator's last request ({"seq", "job_id",
# "action": plan|start|stop, "windrows", "user", "time_s"}), navigation's last plan for it,
# its progress (pose and fix too, so the HMI draws the machine: at least 5 Hz) and the
# windrows navigation plans on ({"windrows": [{"id", "ridge", "outline"}]}, map coordinates).
JOB_REQUEST = "Request"
JOB_PLAN = "Plan"
JOB_PROGRESS = "Progress"
JOB_WINDROWS = "Windrows"
JOB_VARIABLES: tuple[str, ...] = (JOB_REQUEST, JOB_PLAN, JOB_PROGRESS, JOB_WINDROWS)
JOB_ACTIONS: tuple[str, ...] = ("plan", "start", "stop")
MAX_JOB_JSON_BYTES = 64 * 1024


# Turner/Compost/SubmitReadings(Readings: String JSON) -> (Accepted, New): navigation only.
COMPOST = "Compost"
SUBMIT_READINGS = "SubmitReadings"


def node_id(*path: str) -> str:
    """The string identifier of the node at Objects/Turner/<path...> ("Turner.Command.X")."""
    return ".".join((TURNER, *path))
