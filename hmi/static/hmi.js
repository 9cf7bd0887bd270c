// turner HMI: sign-in, the live view (server-sent events), the map, the job.
"use strict";
const $ = (id) => document.getElementById(id);
const NS = "http://www.w3.org/2000/svg";
let me = null, map = null, last = null, picked = new Set(), jobId = "", lastMode = null;
let source = null, preselected = false, lastEventTime = null, lastWhy = null;
window.__modeLog = [];  // {mode, event_time, shown_ms}: the browser test's latency probe

function fmt(v, d = 2) { return (v === null || v === undefined || Number.isNaN(v)) ? "-" : Number(v).toFixed(d); }
function say(id, text, ok = false) { const el = $(id); el.textContent = text; el.className = "msg" + (ok ? " ok" : ""); }

async function api(path, body) {
  const opts = { method: body === undefined ? "GET" : "POST", headers: {}, credentials: "same-origin" };
  if (body !== undefined) {
    opts.headers["Content-Type"] = "application/json";
    if (me) opts.headers["X-CSRF-Token"] = me.csrf;
    opts.body = JSON.stringify(body);
  }
  const resp = await fetch(path, opts);
  let doc = {};
  try { doc = await resp.json(); } catch (e) { doc = {}; }
  return { status: resp.status, doc };
}

async function signIn(ev) {
  ev.preventDefault();
  const r = await api("/api/login", { user: $("user").value, password: $("password").value });
  if (r.status !== 200) { say("login-msg", r.doc.error || ("HTTP " + r.status)); return; }
  $("password").value = "";
  await enter();
}

async function enter() {
  const r = await api("/api/me");
  if (r.status !== 200) { $("signin").hidden = false; $("app").hidden = true; return; }
  me = r.doc;
  $("signin").hidden = true; $("app").hidden = false; $("logout").hidden = false;
  $("who").textContent = me.user + " (" + me.role + ")";
  const viewer = me.role !== "operator";
  for (const id of ["plan", "start", "stop", "reset"]) {
    $(id).disabled = viewer;
    if (viewer) $(id).title = "viewers may look, not act";
  }
  await loadMap();
  connect();
}

async function signOut() {
  await api("/api/logout", {});
  if (source) source.close();
  me = null; location.reload();
}

function connect() {
  if (source) source.close();
  source = new EventSource("/api/stream");
  source.onmessage = (ev) => { render(JSON.parse(ev.data)); };
  source.onerror = () => { /* the browser reconnects by itself; the banner shows the age */ };
}

setInterval(() => {
  const age = last ? (Date.now() / 1000 - last.data_s) : Infinity;
  const seen = last ? (Date.now() - last._seen) / 1000 : Infinity;
  const stale = Math.max(age, seen);
  $("stale").hidden = !(me && stale > 1.0);
  $("stale-age").textContent = Number.isFinite(stale) ? stale.toFixed(1) : "?";
}, 200);

// ---------------------------------------------------------------- the map
function xy(p) { const b = map.bounds; return [p[0] - b[0], b[3] - p[1]]; }
function pts(list) { return list.map((p) => xy(p).map((v) => v.toFixed(2)).join(",")).join(" "); }
function el(name, attrs, parent) {
  const e = document.createElementNS(NS, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

async function loadMap() {
  const r = await api("/api/map");
  if (r.status !== 200) return;
  map = r.doc;
  const b = map.bounds, svg = $("map");
  svg.innerHTML = "";
  svg.setAttribute("viewBox", `0 0 ${(b[2] - b[0]).toFixed(1)} ${(b[3] - b[1]).toFixed(1)}`);
  if (map.image) el("image", { href: map.image, x: 0, y: 0, width: b[2] - b[0], height: b[3] - b[1], preserveAspectRatio: "none" }, svg);
  map.layer = { route: el("polyline", { class: "route", points: "" }, svg) };
  const list = $("pick-list");
  list.innerHTML = "";
  if (!preselected && map.due && map.due.length) { map.due.forEach((w) => picked.add(w)); preselected = true; }
  for (const w of map.windrows) {
    const shape = w.outline.length > 2 ? w.outline : w.ridge;
    const poly = el("polygon", { class: "wr" + (w.due ? " due" : ""), points: pts(shape), "data-id": w.id }, svg);
    poly.addEventListener("click", () => toggle(w.id));
    const c = shape.reduce((a, p) => [a[0] + p[0] / shape.length, a[1] + p[1] / shape.length], [0, 0]);
    const t = el("text", { x: xy(c)[0].toFixed(1), y: xy(c)[1].toFixed(1), "text-anchor": "middle" }, svg);
    t.textContent = w.id;
    const lab = document.createElement("label");
    lab.className = w.due ? "due" : "";
    const box = document.createElement("input");
    box.type = "checkbox"; box.id = "pick-" + w.id; box.value = w.id;
    box.addEventListener("change", () => toggle(w.id, box.checked));
    lab.appendChild(box);
    const turned = w.last_turned ? ", turned " + w.last_turned.slice(0, 16).replace("T", " ") : "";
    lab.appendChild(document.createTextNode("Windrow " + w.id + (w.due ? " (due)" : "") + turned));
    list.appendChild(lab);
  }
  map.layer.trail = el("polyline", { class: "trail", points: "" }, svg);
  map.layer.field = el("polygon", { class: "field", points: "" }, svg);
  map.layer.machine = el("polygon", { class: "machine", points: "" }, svg);
  $("due-note").textContent = (map.windrows.length ? "" : "waiting for navigation's windrows ... ") + (map.due_note || "");
  showPicks();
  if (!map.windrows.length) setTimeout(loadMap, 2000);  // navigation not connected yet
}

function toggle(id, on) {
  if (on === undefined) on = !picked.has(id);
  if (on) picked.add(id); else picked.delete(id);
  showPicks();
}
function showPicks() {
  document.querySelectorAll("#map .wr").forEach((p) => p.classList.toggle("sel", picked.has(p.dataset.id)));
  document.querySelectorAll("#pick-list input").forEach((b) => { b.checked = picked.has(b.value); });
}

function drawMachine(s) {
  if (!map || !map.layer) return;
  const job = s.job || {}, plan = job.plan || {};
  map.layer.route.setAttribute("points", plan.route_xy ? pts(plan.route_xy) : "");
  map.layer.trail.setAttribute("points", s.trail && s.trail.length > 1 ? pts(s.trail) : "");
  if (!s.pose) { map.layer.machine.setAttribute("points", ""); map.layer.field.setAttribute("points", ""); return; }
  const [x, y, yaw] = s.pose, c = Math.cos(yaw), n = Math.sin(yaw);
  const at = (f, l) => [x + f * c - l * n, y + f * n + l * c];
  map.layer.machine.setAttribute("points", pts([at(2.5, 2.2), at(2.5, -2.2), at(-2.5, -2.2), at(-2.5, 2.2)]));
  const len = s.guard && s.guard.field_m ? s.guard.field_m : 0;
  map.layer.field.setAttribute("points", len > 0 ? pts([at(2.5, 2.2), at(2.5 + len, 2.2), at(2.5 + len, -2.2), at(2.5, -2.2)]) : "");
  map.layer.field.classList.toggle("stop", s.guard && s.guard.state && s.guard.state !== "CLEAR");
}

// ----------------------------------------------------------- the live view
function render(s) {
  s._seen = Date.now();
  last = s;
  const m = $("mode");
  m.textContent = s.link.connected ? (s.mode || "-") : "NO LINK";
  m.className = "mode " + (s.mode || "");
  const reason = s.cause && (s.mode === "SAFE_STOP" || s.mode === "FAULT") ? s.cause : s.last_event;
  $("why").textContent = reason || "";
  if (s.mode !== lastMode || s.last_event_time !== lastEventTime || reason !== lastWhy) {
    window.__modeLog.push({ mode: s.mode, mode_changed: s.mode !== lastMode, why: reason, event: s.last_event, event_time: s.last_event_time, shown_ms: Date.now() });
    lastMode = s.mode; lastEventTime = s.last_event_time; lastWhy = reason;
  }
  $("refusal").textContent = s.last_refusal ? s.last_refusal + " (" + (s.last_refusal_time || "").slice(11, 19) + " UTC)" : "none";
  $("faults").textContent = s.faults.length ? s.faults.join(", ") : "none";
  $("faults").className = s.faults.length ? "bad" : "";
  $("clears").textContent = s.clears || "-";
  const t = s.tracks;
  $("tracks").textContent = `L ${fmt(t.left_setpoint_mps)} / ${fmt(t.left_mps)} m/s, R ${fmt(t.right_setpoint_mps)} / ${fmt(t.right_mps)} m/s`;
  $("drum").textContent = `${fmt(s.drum.setpoint_rps, 1)} / ${fmt(s.drum.rps, 1)} rev/s`;
  $("gnss").textContent = (s.gnss.fix || "no data") + (s.gnss.sigma_m != null ? `, ±${fmt(s.gnss.sigma_m * 100, 1)} cm` : "");
  const g = s.guard;
  $("guard").textContent = g.off ? "OFF (no person detection)" : `${g.state || "-"}, nearest object ${fmt(g.nearest_m, 1)} m, field ${fmt(g.field_m, 1)} m`;
  $("guard").className = g.state && g.state !== "CLEAR" ? "bad" : "";
  const l = s.links;
  const age = (v) => (v === null || v === undefined || v < 0) ? "never" : fmt(v, 2) + " s";
  $("links").textContent = `navigation ${age(l.nav_command_age_s)}, MCU ${age(l.mcu_status_age_s)} (${l.mcu_mode || "-"}), guard ${age(l.guard_status_age_s)}, communication ${l.comm ? "up" : "DOWN"}`;
  $("maint").textContent = s.maintenance || "-";
  $("messages").innerHTML = "";
  for (const text of s.messages || []) { const li = document.createElement("li"); li.textContent = text; $("messages").appendChild(li); }
  renderJob(s);
  drawMachine(s);
}

function renderJob(s) {
  const job = s.job || {}, plan = job.plan || {}, p = job.progress || {};
  if (plan.job_id && (!jobId || plan.job_id === job.request.job_id)) jobId = plan.job_id;
  const info = $("plan-info");
  info.innerHTML = "";
  const row = (k, v) => { const dt = document.createElement("dt"); dt.textContent = k; const dd = document.createElement("dd"); dd.textContent = v; info.append(dt, dd); };
  if (plan.job_id) {
    if (plan.drivable) {
      row("Route", `${plan.length_m} m, about ${Math.round(plan.time_s / 60)} min, ${plan.turns} turns`);
      row("Order", plan.order.map((o) => o.windrow_id + (o.reverse ? " (reversed)" : "")).join(", "));
    } else {
      row("Cannot be driven", plan.why || "?");
    }
  } else if (job.request && job.request.action === "plan") {
    row("Planning", "windrows " + (job.request.windrows || []).join(", "));
  }
  const pr = $("progress");
  if (p.job_id && p.windrows_n) {
    const cov = p.coverage || {};
    const cur = p.windrows[Math.min(p.windrow_index, p.windrows_n) - 1];
    pr.textContent = `${p.state}${p.reason ? " (" + p.reason + ")" : ""}: windrow ${p.windrow_index} of ${p.windrows_n}` +
      `, coverage ${Math.round((cov[cur] || 0) * 100)} %, lateral error ${p.lateral_error_m == null ? "-" : fmt(p.lateral_error_m * 100, 1) + " cm"}` +
      `, time left ${Math.round((p.time_left_s || 0) / 60)} min ${Math.round((p.time_left_s || 0) % 60)} s`;
    pr.dataset.state = p.state;
    pr.dataset.coverage = JSON.stringify(cov);
  } else {
    pr.textContent = p.state ? p.state : "";
    pr.dataset.state = p.state || "";
  }
}

// --------------------------------------------------------------- the acts
async function plan() {
  if (!picked.size) { say("job-msg", "pick at least one windrow (tap it on the map or in the list)"); return; }
  const ids = [...picked].sort((a, b) => Number(a) - Number(b));
  const r = await api("/api/job/plan", { windrows: ids });
  if (r.status !== 200) { say("job-msg", r.doc.error || ("HTTP " + r.status)); return; }
  jobId = r.doc.job_id;
  say("job-msg", "planning " + ids.join(", ") + " ...", true);
}

let holdTimer = null, holdStart = 0;
function holdDown(ev) {
  if ($("start").disabled) return;
  ev.preventDefault();
  holdStart = performance.now();
  const hold = (me && me.hold_s) || 1.5;
  holdTimer = setInterval(async () => {
    const held = (performance.now() - holdStart) / 1000;
    $("start-fill").style.width = Math.min(held / hold * 100, 100) + "%";
    if (held >= hold) {
      holdUp();
      const r = await api("/api/job/start", { job_id: jobId, held_s: held });
      say("job-msg", r.status === 200 ? r.doc.message : (r.doc.error || ("HTTP " + r.status)), r.status === 200);
    }
  }, 50);
}
function holdUp() { if (holdTimer) clearInterval(holdTimer); holdTimer = null; $("start-fill").style.width = "0"; }

async function act(path, body) {
  const r = await api(path, body || {});
  say("job-msg", r.status === 200 ? "ok" : (r.doc.error || ("HTTP " + r.status)), r.status === 200);
}

document.addEventListener("DOMContentLoaded", () => {
  $("login-form").addEventListener("submit", signIn);
  $("logout").addEventListener("click", signOut);
  $("plan").addEventListener("click", plan);
  const start = $("start");
  start.addEventListener("pointerdown", holdDown);
  for (const e of ["pointerup", "pointerleave", "pointercancel"]) start.addEventListener(e, holdUp);
  start.addEventListener("keydown", (ev) => { if ((ev.key === " " || ev.key === "Enter") && !holdTimer) holdDown(ev); });
  start.addEventListener("keyup", holdUp);
  $("stop").addEventListener("click", () => act("/api/job/stop", { job_id: jobId }));
  $("reset").addEventListener("click", () => act("/api/reset"));
  enter();
});
