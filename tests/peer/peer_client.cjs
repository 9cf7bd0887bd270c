// An independent OPC-UA client (node-opcua) against the turner PLC, for
// tests/test_opcua_peer.py. One process, steps read from stdin, one JSON line
// answered per step:
//
//   node peer_client.cjs <endpoint> <pki_dir> <own_pki_dir>
//   stdin: "<step> <user> <password> [nav]"
//
// step: "connect" - connect with its own certificate (node-opcua creates it in
//                   own_pki_dir) and log in; {"connected": bool, "error": ...}
//       "check"   - the check list: Machines browse, Command/Status types as Browse
//                   reports them and as each node's HasTypeDefinition says, units,
//                   ranges, SetCommand with good and bad arguments, a Status write
//       "machine" - only the Machines browse (identification, current states)
//       "arm"     - call Turner/Arm; with "nav", from navigation's certificate
//                   (PEER_NAV_CERT / PEER_NAV_KEY)
// The server is pinned: pki_dir/trusted_servers/plc.der into its trust list.
"use strict";
const fs = require("fs");
const path = require("path");
const {
  OPCUAClient,
  OPCUACertificateManager,
  MessageSecurityMode,
  SecurityPolicy,
  DataType,
  VariantArrayType,
  StatusCodes,
  NodeClass,
  BrowseDirection,
  AttributeIds,
  makeBrowsePath,
} = require("node-opcua");

const [endpoint, pkiDir, ownDir] = process.argv.slice(2);
const NS_TURNER = "urn:turner:plc";
const NS_MACHINERY = "http://opcfoundation.org/UA/Machinery/";
const NS_DI = "http://opcfoundation.org/UA/DI/";

async function makeClient(rootFolder) {
  const manager = new OPCUACertificateManager({
    rootFolder,
    automaticallyAcceptUnknownCertificate: false,
  });
  await manager.initialize();
  // Pin the PLC's server certificate (README step 2).
  const pinned = fs.readFileSync(path.join(pkiDir, "trusted_servers", "plc.der"));
  await manager.trustCertificate(pinned);
  const options = {
    applicationName: "turner peer (node-opcua)",
    applicationUri: process.env.NAV_CERT ? "urn:turner:nav" : "urn:turner:peer:node-opcua",
    securityMode: MessageSecurityMode.SignAndEncrypt,
    securityPolicy: SecurityPolicy.Basic256Sha256,
    endpointMustExist: false,
    clientCertificateManager: manager,
    connectionStrategy: { maxRetry: 0, initialDelay: 100, maxDelay: 200 },
    requestedSessionTimeout: 20000,
  };
  if (process.env.NAV_CERT) {
    options.certificateFile = process.env.NAV_CERT;
    options.privateKeyFile = process.env.NAV_KEY;
  }
  return OPCUAClient.create(options);
}

function code(sc) {
  return sc.name;
}

async function nsIndex(s, uri) {
  const dv = await s.read({ nodeId: "i=2255", attributeId: AttributeIds.Value });
  return dv.value.value.indexOf(uri);
}

async function browse(s, nodeId) {
  const r = await s.browse({
    nodeId,
    browseDirection: BrowseDirection.Forward,
    referenceTypeId: "HierarchicalReferences",
    includeSubtypes: true,
    resultMask: 63,
  });
  return r.references || [];
}

async function child(s, nodeId, name) {
  for (const ref of await browse(s, nodeId)) {
    if (ref.browseName.name === name) return ref;
  }
  throw new Error(`no ${name} under ${nodeId.toString()}`);
}

async function value(s, nodeId) {
  const dv = await s.read({ nodeId, attributeId: AttributeIds.Value });
  return dv.value.value;
}

async function machineView(s) {
  const mns = await nsIndex(s, NS_MACHINERY);
  const machines = await child(s, "i=85", "Machines");
  const machine = await child(s, machines.nodeId, "CompostTurner");
  const ident = await child(s, machine.nodeId, "Identification");
  const out = { identification: {}, identificationType: ident.typeDefinition.toString() };
  for (const ref of await browse(s, ident.nodeId)) {
    const v = await value(s, ref.nodeId);
    out.identification[ref.browseName.name] = v && v.text !== undefined ? v.text : v;
  }
  const blocks = await child(s, machine.nodeId, "MachineryBuildingBlocks");
  for (const name of ["MachineryItemState", "MachineryOperationMode"]) {
    const sm = await child(s, blocks.nodeId, name);
    const current = await child(s, sm.nodeId, "CurrentState");
    const id = await child(s, current.nodeId, "Id");
    const stateNode = await value(s, id.nodeId);
    const stateName = await s.read({ nodeId: stateNode, attributeId: AttributeIds.BrowseName });
    out[name] = {
      current: (await value(s, current.nodeId)).text,
      id: stateName.value.value.name,
      type: sm.typeDefinition.toString(),
    };
  }
  const organizes = await s.browse({
    nodeId: machine.nodeId,
    browseDirection: BrowseDirection.Forward,
    referenceTypeId: "Organizes",
    includeSubtypes: false,
    resultMask: 63,
  });
  out.organizes = organizes.references.map((r) => r.browseName.name);
  out.machineryNamespace = mns;
  return out;
}

function arg(dataType, value) {
  return { dataType, arrayType: VariantArrayType.Scalar, value };
}

async function setCommand(s, objectId, methodId, args) {
  const r = await s.call({ objectId, methodId, inputArguments: args });
  return { status: code(r.statusCode), args: (r.inputArgumentResults || []).map(code) };
}

async function check(s) {
  const ns = await nsIndex(s, NS_TURNER);
  const out = { machine: await machineView(s), variables: {}, calls: {} };
  // Types as Browse reports them and as each node's own HasTypeDefinition says.
  const turner = `ns=${ns};s=Turner`;
  for (const folder of ["Command", "Status"]) {
    for (const ref of await browse(s, `ns=${ns};s=Turner.${folder}`)) {
      if (ref.nodeClass !== NodeClass.Variable) continue;
      const own = await s.browse({
        nodeId: ref.nodeId,
        browseDirection: BrowseDirection.Forward,
        referenceTypeId: "HasTypeDefinition",
        resultMask: 63,
      });
      const entry = {
        browseType: ref.typeDefinition.toString(),
        ownType: own.references[0].nodeId.toString(),
      };
      const props = {};
      for (const p of await browse(s, ref.nodeId)) props[p.browseName.name] = p.nodeId;
      if (props.EngineeringUnits) {
        entry.unit = (await value(s, props.EngineeringUnits)).displayName.text;
      }
      if (props.EURange) {
        const r = await value(s, props.EURange);
        entry.range = [r.low, r.high];
      }
      out.variables[`${folder}.${ref.browseName.name}`] = entry;
    }
  }
  const command = `ns=${ns};s=Turner.Command`;
  const method = `ns=${ns};s=Turner.Command.SetCommand`;
  const good = (seq, v = 0.0) => [
    arg(DataType.Double, v),
    arg(DataType.Double, 0.0),
    arg(DataType.Boolean, false),
    arg(DataType.UInt64, [0, seq]),
  ];
  const cases = {
    good: [command, good(1)],
    nan: [command, [arg(DataType.Double, NaN), ...good(2).slice(1)]],
    out_of_range: [command, good(3, 99.0)],
    wrong_type: [command, [arg(DataType.Float, 0.0), ...good(4).slice(1)]],
    missing: [command, good(5).slice(0, 3)],
    too_many: [command, [...good(6), arg(DataType.Double, 0.0)]],
    good_again: [command, good(7)],
    replay: [command, good(7)],
    on_turner: [turner, good(8)],
  };
  for (const [name, [obj, args]] of Object.entries(cases)) {
    out.calls[name] = await setCommand(s, obj, method, args);
  }
  // Status is read-only: a write is refused.
  const w = await s.write({
    nodeId: `ns=${ns};s=Turner.Status.Mode`,
    attributeId: AttributeIds.Value,
    value: { value: { dataType: DataType.String, value: "AUTO" } },
  });
  out.statusWrite = code(w);
  return out;
}

async function once(what, userName, userPassword, env) {
  const saved = { NAV_CERT: process.env.NAV_CERT, NAV_KEY: process.env.NAV_KEY };
  Object.assign(process.env, env || {});
  if (!env) {
    delete process.env.NAV_CERT;
    delete process.env.NAV_KEY;
  }
  const client = await makeClient(env ? ownDir + "-nav" : ownDir);
  for (const [k, v] of Object.entries(saved)) {
    if (v === undefined) delete process.env[k];
    else process.env[k] = v;
  }
  let s;
  const result = { step: what };
  try {
    await client.connect(endpoint);
    s = await client.createSession({ type: 1, userName, password: userPassword });
    result.connected = true;
    if (what === "check") Object.assign(result, await check(s));
    if (what === "machine") result.machine = await machineView(s);
    if (what === "arm") {
      const ns = await nsIndex(s, NS_TURNER);
      const r = await s.call({
        objectId: `ns=${ns};s=Turner`,
        methodId: `ns=${ns};s=Turner.Arm`,
        inputArguments: [],
      });
      result.arm = code(r.statusCode);
    }
  } catch (err) {
    result.connected = result.connected || false;
    result.error = String(err && err.message ? err.message : err).split("\n")[0];
  } finally {
    try {
      if (s) await s.close();
      await client.disconnect();
    } catch (e) {
      /* closing a refused connection */
    }
  }
  process.stdout.write(JSON.stringify(result) + "\n");
  return result;
}

// Steps on request, one line each on stdin: "<step> <user> <password> [nav]";
// loading node-opcua costs seconds on a busy machine, so one process does them all.
async function main() {
  const readline = require("readline");
  const rl = readline.createInterface({ input: process.stdin });
  process.stdout.write(JSON.stringify({ step: "ready" }) + "\n");
  for await (const line of rl) {
    const [what, u, p, nav] = line.trim().split(" ");
    if (!what || what === "quit") break;
    const env = nav ? { NAV_CERT: process.env.PEER_NAV_CERT, NAV_KEY: process.env.PEER_NAV_KEY } : null;
    await once(what, u, p, env);
  }
}

main().then(
  () => process.exit(0),
  (err) => {
    process.stdout.write(JSON.stringify({ step: "crash", error: String(err) }) + "\n");
    process.exit(1);
  },
);
