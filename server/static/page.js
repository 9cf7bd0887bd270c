// The plant page: the map of windrows coloured by the latest daily mean, and the
// daily min/mean/max series of the chosen windrow with its turning days marked.
"use strict";

const QUANT = {
  temperature: { key: "latest_temperature_c", label: "core temperature (°C)", lo: 20, hi: 75 },
  ch4: { key: "latest_ch4_pct_vol", label: "CH4 (%vol)", lo: 0, hi: 8 },
};
const SCALE = [[0, "#2c7bb6"], [0.25, "#abd9e9"], [0.5, "#ffffbf"], [0.75, "#fdae61"], [1, "#d7191c"]];
let plant = null;
let selected = null;

function hexToRgb(h) { return [1, 3, 5].map(i => parseInt(h.slice(i, i + 2), 16)); }
function colourAt(t) {
  t = Math.min(1, Math.max(0, t));
  for (let i = 1; i < SCALE.length; i++) {
    if (t <= SCALE[i][0]) {
      const [t0, c0] = SCALE[i - 1], [t1, c1] = SCALE[i];
      const f = (t - t0) / (t1 - t0), a = hexToRgb(c0), b = hexToRgb(c1);
      return `rgb(${a.map((v, k) => Math.round(v + f * (b[k] - v))).join(",")})`;
    }
  }
  return SCALE[SCALE.length - 1][1];
}

// A windrow's base outline: the ridge offset by half the base width to each side.
function outline(coords, width) {
  const half = width / 2, left = [], right = [];
  for (let i = 0; i < coords.length; i++) {
    const p = coords[Math.max(0, i - 1)], n = coords[Math.min(coords.length - 1, i + 1)];
    let dx = n[0] - p[0], dy = n[1] - p[1];
    const len = Math.hypot(dx, dy) || 1; dx /= len; dy /= len;
    left.push([coords[i][0] - dy * half, coords[i][1] + dx * half]);
    right.push([coords[i][0] + dy * half, coords[i][1] - dx * half]);
  }
  const ring = left.concat(right.reverse());
  ring.push(ring[0]);
  return ring;
}

function drawMap() {
  const q = QUANT[document.getElementById("colour-by").value];
  const traces = [];
  for (const f of plant.features) {
    const p = f.properties, v = p[q.key];
    const ring = outline(f.geometry.coordinates, p.base_width_m || 2.8);
    const colour = v === undefined ? "#bbbbbb" : colourAt((v - q.lo) / (q.hi - q.lo));
    traces.push({
      type: "scatter", mode: "lines", fill: "toself", fillcolor: colour,
      x: ring.map(c => c[0]), y: ring.map(c => c[1]), name: String(p.id),
      line: { color: String(p.id) === selected ? "#000" : "#555", width: String(p.id) === selected ? 3 : 1 },
      hoverinfo: "text", customdata: ring.map(() => String(p.id)),
      text: `${p.id}: ${v === undefined ? "no data" : v + " " + q.label}` + (p.latest_day ? ` (${p.latest_day})` : ""),
      showlegend: false,
    });
  }
  // Labels and the colour bar (an invisible marker trace carries the scale).
  traces.push({
    type: "scatter", mode: "text", showlegend: false, hoverinfo: "skip",
    x: plant.features.map(f => f.geometry.coordinates[0][0]),
    y: plant.features.map(f => f.geometry.coordinates[0][1]),
    text: plant.features.map(f => String(f.properties.id)), textposition: "top left",
  });
  traces.push({
    type: "scatter", mode: "markers", x: [null], y: [null], showlegend: false, hoverinfo: "skip",
    marker: { colorscale: SCALE, cmin: q.lo, cmax: q.hi, color: [q.lo], showscale: true,
              colorbar: { title: { text: q.label, side: "right" } } },
  });
  const layout = {
    margin: { l: 50, r: 10, t: 10, b: 40 }, hovermode: "closest",
    xaxis: { title: { text: "east (m)" }, scaleanchor: "y", scaleratio: 1 },
    yaxis: { title: { text: "north (m)" } },
  };
  Plotly.react("map", traces, layout, { displaylogo: false, responsive: true });
  const map = document.getElementById("map");
  map.removeAllListeners && map.removeAllListeners("plotly_click");
  map.on("plotly_click", ev => {
    const id = ev.points[0].customdata;
    if (id) { document.getElementById("windrow-select").value = id; select(id); }
  });
}

function band(x, lo, hi, mean, colour, name, axis) {
  const fill = colour.replace("rgb", "rgba").replace(")", ",0.25)");
  return [
    { x, y: hi, type: "scatter", mode: "lines", line: { width: 0 }, showlegend: false, hoverinfo: "skip", xaxis: "x", yaxis: axis },
    { x, y: lo, type: "scatter", mode: "lines", line: { width: 0 }, fill: "tonexty", fillcolor: fill, name: name + " min-max", xaxis: "x", yaxis: axis },
    { x, y: mean, type: "scatter", mode: "lines", line: { color: colour, width: 2 }, name: name + " mean", xaxis: "x", yaxis: axis },
  ];
}

async function select(id) {
  selected = id;
  drawMap();
  const r = await fetch(`/api/windrows/${encodeURIComponent(id)}/daily?plant=${encodeURIComponent(plant.plant_id)}`);
  const data = await r.json();
  const d = data.days, x = d.map(r => r.day);
  const traces = [
    ...band(x, d.map(r => r.temperature_min_c), d.map(r => r.temperature_max_c), d.map(r => r.temperature_mean_c), "rgb(215,25,28)", "temperature", "y"),
    ...band(x, d.map(r => r.co2_min_ppm), d.map(r => r.co2_max_ppm), d.map(r => r.co2_mean_ppm), "rgb(90,90,90)", "CO2", "y2"),
    ...band(x, d.map(r => r.ch4_min_pct_vol), d.map(r => r.ch4_max_pct_vol), d.map(r => r.ch4_mean_pct_vol), "rgb(44,123,182)", "CH4", "y3"),
  ];
  const turned = d.filter(r => r.turned).map(r => r.day);
  const shapes = turned.map(day => ({
    type: "line", xref: "x", yref: "paper", x0: day, x1: day, y0: 0, y1: 1,
    line: { color: "rgba(60,120,40,0.55)", width: 1, dash: "dot" },
  }));
  traces.push({ x: turned, y: turned.map(() => null), type: "scatter", mode: "markers",
                marker: { color: "rgba(60,120,40,0.8)", symbol: "line-ns-open", size: 12 }, name: "turned", xaxis: "x", yaxis: "y" });
  const layout = {
    margin: { l: 60, r: 10, t: 10, b: 40 }, shapes, hovermode: "x unified",
    grid: { rows: 3, columns: 1, pattern: "coupled" },
    yaxis: { title: { text: "core °C" } }, yaxis2: { title: { text: "CO2 ppm" } }, yaxis3: { title: { text: "CH4 %vol" } },
    xaxis: { type: "date" }, legend: { orientation: "h", y: -0.08 },
  };
  Plotly.react("series", traces, layout, { displaylogo: false, responsive: true });
  document.getElementById("series-title").textContent =
    `Windrow ${id}: daily min / mean / max over ${d.length} days, ${turned.length} turnings`;
  document.getElementById("status").textContent = `${plant.features.length} windrows; ${id}: ${d.length} days`;
  const link = document.getElementById("report-link");
  link.href = `/windrows/${encodeURIComponent(id)}/report`;
  link.textContent = `hygienisation record of ${id}`;
  document.body.dataset.seriesDays = String(d.length);
}

function li(text, cls) {
  const e = document.createElement("li");
  e.textContent = text;
  if (cls) e.className = cls;
  return e;
}

// The night's plan: the due windrows, why, and the suggested order.
async function loadPlan() {
  const day = document.getElementById("plan-date").value;
  const r = await fetch(`/api/plan?date=${encodeURIComponent(day)}`);
  const plan = await r.json();
  const list = document.getElementById("plan-list");
  list.innerHTML = "";
  const why = Object.fromEntries(plan.due.map(d => [d.windrow_id, d]));
  for (const o of plan.order) {
    const d = why[o.windrow_id];
    list.appendChild(li(`${o.windrow_id} (${d.phase}, day ${d.age_days}${o.reverse ? ", from its end" : ""}): `
      + d.reasons.map(x => x.text).join("; "), "due"));
  }
  if (!plan.due.length) list.appendChild(li("nothing due this night"));
  document.body.dataset.planDue = plan.due.map(d => d.windrow_id).join(",");
  const al = await (await fetch(`/api/alerts?date=${encodeURIComponent(day)}`)).json();
  const alerts = document.getElementById("alerts-list");
  alerts.innerHTML = "";
  for (const a of al.alerts) alerts.appendChild(li(`${a.windrow_id}: ${a.kind}: ${a.text}`, "alert " + a.kind));
  if (!al.alerts.length) alerts.appendChild(li("no alerts"));
  document.body.dataset.alerts = al.alerts.map(a => a.kind + ":" + a.windrow_id).join(",");
  document.body.dataset.planDay = day;
  const jr = await fetch("/api/jobs/recent");
  const jobs = jr.ok ? (await jr.json()).jobs : [];
  const jl = document.getElementById("jobs-list");
  jl.innerHTML = "";
  for (const j of jobs) {
    const turned = j.turned.map(t => `${t.windrow_id} ${Math.round(t.coverage * 100)} %`).join(", ") || "nothing";
    const skipped = j.skipped.length ? "; not turned: " + j.skipped.map(t => `${t.windrow_id} (${t.reason})`).join(", ") : "";
    jl.appendChild(li(`${j.finished_utc.slice(0, 16).replace("T", " ")} ${j.turner_id} ${j.job_id}: turned ${turned}${skipped}`, "job"));
  }
  if (!jobs.length) jl.appendChild(li("no job reported yet"));
  document.body.dataset.jobs = jobs.map(j => j.job_id).join(",");
}

async function load() {
  const who = await fetch("/api/me");
  if (who.status === 401) { window.location = "/login"; return; }
  const me = await who.json();
  document.getElementById("user-name").textContent = `${me.user} (${me.role})`;
  const pd = document.getElementById("plan-date");
  if (!pd.value) pd.value = new Date().toISOString().slice(0, 10);
  await loadPlan();
  const r = await fetch("/api/plant");
  plant = await r.json();
  document.getElementById("plant-name").textContent = plant.plant_id || "(no data yet)";
  const sel = document.getElementById("windrow-select");
  sel.innerHTML = "";
  for (const f of plant.features) {
    const o = document.createElement("option");
    o.value = o.textContent = String(f.properties.id);
    sel.appendChild(o);
  }
  document.body.dataset.windrows = String(plant.features.length);
  if (plant.features.length) await select(String(plant.features[0].properties.id));
  else { drawMap(); document.getElementById("status").textContent = "no windrows yet"; }
}

document.getElementById("colour-by").addEventListener("change", drawMap);
document.getElementById("plan-date").addEventListener("change", () => loadPlan());
document.getElementById("windrow-select").addEventListener("change", ev => select(ev.target.value));
load().catch(err => { document.getElementById("status").textContent = "error: " + err; });
