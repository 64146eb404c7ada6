// pvq HMI page: draws the feeder once (/ws "feeder"), then redraws the live state on every "state" message.
// Read-only: the page sends nothing. Every value shown carries its full-precision number in data-value, and
// every row the sim time of the message it comes from in data-t, so a script can compare it with the bag.
"use strict";

const SMALL = { displayModeBar: false, responsive: true };
const hmi = { feeder: null, state: null, history: null, busIndex: new Map(), selected: null, drawn: false };
window.pvqHmi = hmi;

const $ = (id) => document.getElementById(id);
const fmt = (x, digits = 4) => (x === null || x === undefined || Number.isNaN(x)) ? "-" : Number(x).toFixed(digits);
const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));
const cell = (value, digits, cls = "", id = "") =>
  `<td class="${cls}"${id ? ` id="${id}"` : ""} data-value="${value === null || value === undefined ? "" : value}">` +
  `${fmt(value, digits)}</td>`;
const word = (text, cls) => `<td class="${esc(cls || text)}">${esc(text)}</td>`;

function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onopen = () => { $("connection").textContent = "connected"; $("connection").className = "up"; };
  ws.onclose = () => {
    $("connection").textContent = "disconnected (retrying)"; $("connection").className = "down";
    setTimeout(connect, 2000);
  };
  ws.onmessage = (event) => {
    const message = JSON.parse(event.data);
    if (message.type === "feeder") { hmi.feeder = message.data; drawFeeder(); }
    else if (message.type === "history") { hmi.history = message.data; }
    else if (message.type === "state") { hmi.state = message.data; appendHistory(message.data); scheduleRender(); }
  };
}

// ---- the one-line diagram ---------------------------------------------------------------------------------
function drawFeeder() {
  const f = hmi.feeder;
  $("title").textContent = `pvq - ${f.title}`;
  f.buses.forEach((b, k) => { hmi.busIndex.set(String(b.bus), k); hmi.busIndex.set(String(b.name).toLowerCase(), k); });
  const pos = new Map(f.buses.map((b) => [b.bus, b]));
  const xs = [], ys = [], mx = [], my = [];
  for (const br of f.branches) {
    const a = pos.get(br.from), b = pos.get(br.to);
    xs.push(a.x, b.x, null); ys.push(a.y, b.y, null);
    mx.push((a.x + b.x) / 2); my.push((a.y + b.y) / 2);
  }
  const lines = { x: xs, y: ys, mode: "lines", line: { color: "#8899aa", width: 2 }, hoverinfo: "skip",
                  name: "branches" };
  const flows = { x: mx, y: my, mode: f.buses.length <= 60 ? "markers+text" : "markers", name: "flows",
                  marker: { size: 7, color: "rgba(0,0,0,0)" }, textposition: "middle right",
                  textfont: { size: 10, color: "#555" }, hovertemplate: "%{customdata}<extra></extra>",
                  customdata: f.branches.map((br) => `${br.from}-${br.to}`), text: f.branches.map(() => "") };
  const few = f.buses.length <= 60;                  // bus numbers written beside the markers
  const buses = { x: f.buses.map((b) => b.x), y: f.buses.map((b) => b.y), mode: few ? "markers+text" : "markers",
                  name: "buses", type: few ? "scatter" : "scattergl",
                  text: f.buses.map((b) => f.buses.length <= 60 ? String(b.bus) : ""), textposition: "middle right",
                  marker: { size: f.buses.length <= 60 ? 16 : 8, symbol: f.buses.map(symbolOf),
                            color: f.buses.map(() => 1.0), cmin: 0.93, cmax: 1.07, colorscale: "RdBu",
                            reversescale: true,
                            colorbar: { title: { text: "V pu" }, thickness: 12 }, line: { width: 1, color: "#333" } },
                  hovertemplate: "%{customdata}<extra></extra>", customdata: f.buses.map((b) => `bus ${b.bus}`) };
  const layout = { margin: { l: 10, r: 10, t: 10, b: 10 }, showlegend: false, dragmode: "pan",
                   xaxis: { visible: false },
                   yaxis: { visible: false, scaleanchor: f.buses.length <= 60 ? "x" : undefined },
                   uirevision: "keep" };
  Plotly.newPlot("diagram", [lines, flows, buses], layout, { scrollZoom: true, displaylogo: false, responsive: true });
  $("diagram").on("plotly_click", (event) => {
    const point = event.points.find((p) => p.curveNumber === 2);
    if (point) { selectBus(f.buses[point.pointIndex].bus, false); }
  });
  hmi.drawn = true;
  if (hmi.state) { render(); }
}

function symbolOf(b) {
  if (b.bus === hmi.feeder.substation_bus) { return "square"; }
  return b.plant ? "triangle-up" : "circle";
}

function busColours() {
  const g = hmi.state && hmi.state.grid;
  const f = hmi.feeder;
  if (!g) { return null; }
  const v = new Map(g.bus.map((b, k) => [b, g.v_pu[k]]));
  return f.buses.map((b) => v.has(b.bus) ? v.get(b.bus) : null);
}

function renderDiagram() {
  if (!hmi.drawn || !hmi.state.grid) { return; }
  const s = hmi.state;
  const key = `${s.grid.t_s} ${hmi.selected} ${s.inverters.map((p) => `${p.t_s}${p.mode}`).join()} ` +
              `${s.meters.map((m) => m.t_s).join()}`;
  if (key === hmi.diagramKey) { return; }           // nothing new to draw
  hmi.diagramKey = key;
  const f = hmi.feeder, colours = busColours();
  const outside = (b, k) => colours[k] !== null && (colours[k] < b.v_min_pu || colours[k] > b.v_max_pu);
  const outline = f.buses.map((b, k) => (outside(b, k) ? "#ff0000" : "#333"));
  const widths = f.buses.map((b, k) => (hmi.selected === b.bus ? 4 : (outline[k] === "#ff0000" ? 3 : 1)));
  const plants = new Map(s.inverters.map((p) => [p.bus, p])), meters = new Map(s.meters.map((m) => [m.bus, m]));
  const hover = f.buses.map((b, k) => {
    let text = `bus ${b.bus} ${b.name !== String(b.bus) ? b.name : ""}<br>` +
               `V ${fmt(colours[k])} pu (limits ${b.v_min_pu}-${b.v_max_pu})`;
    const plant = plants.get(b.bus);
    if (plant) { text += `<br>plant P ${fmt(plant.p_mw)} MW Q ${fmt(plant.q_mvar)} Mvar (${plant.mode})`; }
    const meter = meters.get(b.bus);
    if (meter) { text += `<br>load P ${fmt(meter.p_mw)} MW Q ${fmt(meter.q_mvar)} Mvar`; }
    return text;
  });
  const flowText = f.branches.map((br, k) => {
    if (!s.flows) { return `${br.from}-${br.to}`; }
    const loading = s.flows.loading_pct[k];
    return `branch ${br.from}-${br.to}<br>P ${fmt(s.flows.p_from_mw[k])} MW, Q ${fmt(s.flows.q_from_mvar[k])} Mvar` +
           (loading === null ? "" : `<br>loading ${fmt(loading, 1)} %`);
  });
  // on a small feeder each branch is labelled with its flow; on a big one the hover says it
  const labels = f.buses.length <= 60 && s.flows
    ? f.branches.map((br, k) => `${fmt(s.flows.p_from_mw[k], 3)} MW, ${fmt(s.flows.q_from_mvar[k], 3)} Mvar`)
    : f.branches.map(() => "");
  Plotly.restyle("diagram", { customdata: [flowText], text: [labels] }, [1]);
  Plotly.restyle("diagram", { "marker.color": [colours], "marker.line.color": [outline], "marker.line.width": [widths],
                              customdata: [hover] }, [2]);
}

function selectBus(query, zoom = true) {
  const k = hmi.busIndex.get(String(query).trim().toLowerCase());
  if (k === undefined) { $("search-message").textContent = `no bus ${query}`; return; }
  $("search-message").textContent = "";
  const b = hmi.feeder.buses[k];
  hmi.selected = b.bus;
  if (zoom && hmi.feeder.buses.length > 60) {       // a small feeder is all in view already
    const span = Math.max(3, Math.sqrt(hmi.feeder.buses.length));
    Plotly.relayout("diagram", { "xaxis.range": [b.x - span, b.x + span], "yaxis.range": [b.y - span, b.y + span] });
  }
  render();
}

function renderBusInfo() {
  const s = hmi.state, g = s && s.grid;
  if (hmi.selected === null || !g) { $("bus-info").innerHTML = ""; return; }
  const k = g.bus.indexOf(hmi.selected);
  const b = hmi.feeder.buses[hmi.busIndex.get(String(hmi.selected))];
  const v = g.v_pu[k];
  const band = v < b.v_min_pu || v > b.v_max_pu ? "violation" : "ok";
  $("bus-info").innerHTML =
    `<tr data-t="${g.t_s}"><td>bus ${b.bus} (${esc(b.name)}) V pu</td>${cell(v, 4, band)}` +
    `<td>angle deg</td>${cell(g.angle_deg[k], 3)}<td>limits</td><td>${b.v_min_pu}-${b.v_max_pu}</td></tr>`;
  $("bus-info").querySelector("td[data-value]").id = "selected-v";
}

// ---- tables -----------------------------------------------------------------------------------------------
// States that come faster than the page draws are coalesced: only the newest is drawn.
function scheduleRender() {
  if (hmi.pending) { return; }
  hmi.pending = true;
  requestAnimationFrame(() => { hmi.pending = false; render(); });
}

function render() {
  const s = hmi.state;
  if (!s) { return; }
  $("sim-time").textContent = fmt(s.t_s, 2); $("sim-time").dataset.value = s.t_s;
  if (s.progress !== null) {
    $("progress-bar").style.width = `${(100 * s.progress).toFixed(1)}%`;
    $("progress-text").textContent = `${(100 * s.progress).toFixed(0)} %`;
  }
  const g = s.grid;
  if (g) { $("grid-time").textContent = fmt(g.t_s, 2); $("grid-time").dataset.value = g.t_s; }
  renderSubstation(s); renderInverters(s); renderMeters(s); renderLinks(s); renderSecurity(s); renderEvents(s);
  renderDiagram(); renderBusInfo(); renderSeries();
}

function renderSubstation(s) {
  const g = s.grid, d = s.dispatcher;
  let rows = "";
  if (g) {
    rows += `<tr data-t="${g.t_s}"><td>V substation pu</td>${cell(g.v_substation_pu, 4, "", "v-substation")}` +
            "<td>power flow</td>" +
            word(g.converged ? "converged" : "not converged", g.converged ? "ok" : "alarm") + "</tr>";
    rows += `<tr data-t="${g.t_s}"><td>P substation MW</td>${cell(g.p_substation_mw, 4, "", "p-substation")}` +
            `<td>Q substation Mvar</td>${cell(g.q_substation_mvar, 4, "", "q-substation")}</tr>`;
    rows += `<tr data-t="${g.t_s}"><td>losses kW</td>${cell(g.losses_kw, 3, "", "losses-kw")}` +
            `<td>losses kvar</td>${cell(g.losses_kvar, 3)}</tr>`;
  }
  if (d) {
    rows += `<tr data-t="${d.t_s}"><td>dispatch</td><td data-value="${d.dispatch_id}">#${d.dispatch_id}</td>` +
            `<td>OPF</td>${word(d.solver_status, d.success ? "ok" : "alarm")}</tr>`;
    rows += `<tr data-t="${d.t_s}"><td>solve ms</td>${cell(d.solve_ms, 1)}` +
            `<td>OPF losses kW</td>${cell(d.objective_losses_kw, 3)}</tr>`;
    const missing = d.missing_inputs.concat(d.unavailable_inputs);
    rows += `<tr data-t="${d.t_s}"><td>alarm</td>${word(d.alarm, d.alarm === "none" ? "ok" : "alarm")}` +
            `<td>inputs missing</td><td>${esc(missing.join(", ") || "none")}</td></tr>`;
  } else {
    rows += "<tr><td>dispatcher</td><td>no status yet</td><td></td><td></td></tr>";
  }
  $("substation").innerHTML = rows;
}

function renderInverters(s) {
  const body = s.inverters.filter((p) => p.p_mw !== undefined).map((p) =>
    `<tr id="inverter-${p.bus}" data-t="${p.t_s}"><td>${p.bus}</td>${cell(p.p_mw, 4)}${cell(p.q_mvar, 4)}` +
    `${cell(p.q_cmd_mvar, 4)}${cell(p.s_rating_mva, 3)}${cell(p.q_available_mvar, 4)}${cell(p.v_pu, 4)}` +
    `${word(p.mode, p.mode === "dispatched" ? "ok" : "fallback")}${word(p.link)}</tr>`).join("");
  document.querySelector("#inverters tbody").innerHTML = body;
  const plants = s.inverters.filter((p) => p.s_rating_mva);
  const circle = { x: [], y: [], mode: "lines", line: { color: "#bbb" }, hoverinfo: "skip", name: "|S| = rating" };
  for (let a = 0; a <= 64; a += 1) {
    circle.x.push(Math.cos(Math.PI * a / 32)); circle.y.push(Math.sin(Math.PI * a / 32));
  }
  const now = { x: plants.map((p) => p.q_mvar / p.s_rating_mva), y: plants.map((p) => p.p_mw / p.s_rating_mva),
                text: plants.map((p) => String(p.bus)), mode: "markers+text", textposition: "top center",
                marker: { size: 10, color: "#1f77b4" }, name: "(Q, P) / S" };
  const cmd = { x: plants.map((p) => p.q_cmd_mvar / p.s_rating_mva), y: plants.map((p) => p.p_mw / p.s_rating_mva),
                mode: "markers", marker: { size: 12, symbol: "x-thin-open", color: "#d62728", line: { width: 2 } },
                name: "Qcmd / S" };
  Plotly.react("capability", [circle, now, cmd], {
    margin: { l: 40, r: 10, t: 10, b: 35 }, xaxis: { title: { text: "Q / S" }, range: [-1.1, 1.1], zeroline: true },
    yaxis: { title: { text: "P / S" }, range: [-0.05, 1.1], scaleanchor: "x" }, legend: { orientation: "h", y: -0.3 },
    uirevision: "keep" }, SMALL);
}

function renderMeters(s) {
  document.querySelector("#meters tbody").innerHTML = s.meters.map((m) => {
    const breakers = Object.entries(m.breakers || {}).map(([name, closed]) =>
      `<span class="${closed ? "closed" : "open"}" data-breaker="${esc(name)}">` +
      `${esc(name)} ${closed ? "closed" : "open"}</span>`).join(" ");
    return `<tr id="meter-${m.bus}" data-t="${m.t_s}"><td>${m.bus}</td>${cell(m.p_mw, 4)}${cell(m.q_mvar, 4)}` +
           `${cell(m.v_pu, 4)}<td>${breakers}</td></tr>`;
  }).join("");
}

function renderLinks(s) {
  document.querySelector("#links tbody").innerHTML = s.links.map((l) =>
    `<tr data-link="${esc(l.link)} ${esc(l.direction)}" data-t="${l.t_s}">` +
    `<td>${esc(l.link)}</td><td>${esc(l.direction)}</td>` +
    `${word(l.state)}${cell(l.loss_pct, 1)}<td>${l.delivered}</td><td>${l.dropped}</td></tr>`).join("") ||
    "<tr><td colspan=6>no link faults in this run</td></tr>";
}

function renderSecurity(s) {
  document.querySelector("#security tbody").innerHTML = s.security.map((e) =>
    `<tr><td>${esc(e.reporter)}</td><td class="alarm">${esc(e.kind)}</td><td>${esc(e.source)}</td><td>${e.count}</td>` +
    `<td>${esc(e.detail)}</td></tr>`).join("") || "<tr><td colspan=5>none</td></tr>";
}

function renderEvents(s) {
  $("events").innerHTML = s.events.slice().reverse().map((e) =>
    `<li data-kind="${esc(e.kind)}"><span class="kind">${esc(e.kind)}</span> ${fmt(e.t_s, 2)} s: ` +
    `${esc(e.text)}</li>`).join("");
}

// ---- time series ------------------------------------------------------------------------------------------
function appendHistory(s) {
  const h = hmi.history, g = s.grid;
  if (!h || !g) { return; }
  const last = h.t_s.length ? h.t_s[h.t_s.length - 1] : -Infinity;
  if (g.t_s <= last) { return; }
  const row = { t_s: g.t_s, v_min_pu: Math.min(...g.v_pu), v_max_pu: Math.max(...g.v_pu),
                p_substation_mw: g.p_substation_mw, q_substation_mvar: g.q_substation_mvar, losses_kw: g.losses_kw };
  for (const p of s.inverters) { row[`q_mvar ${p.bus}`] = p.q_mvar; row[`q_cmd_mvar ${p.bus}`] = p.q_cmd_mvar; }
  const n = h.t_s.length;
  for (const [key, value] of Object.entries(row)) {
    if (!(key in h)) { h[key] = new Array(n).fill(null); }
    h[key].push(value === undefined ? null : value);
  }
  for (const key of Object.keys(h)) { if (h[key].length < n + 1) { h[key].push(null); } }
  if (n + 1 > 4000) { for (const key of Object.keys(h)) { h[key] = h[key].filter((_, k) => k % 2 === 0); } }
}

function renderSeries() {
  const h = hmi.history, f = hmi.feeder;
  if (!h || !f || !h.t_s.length || h.t_s[h.t_s.length - 1] === hmi.seriesDrawnAt) { return; }
  hmi.seriesDrawnAt = h.t_s[h.t_s.length - 1];
  const lo = Math.min(...f.buses.map((b) => b.v_min_pu)), hi = Math.max(...f.buses.map((b) => b.v_max_pu));
  const axis = (text) => ({ title: { text } });
  const base = { margin: { l: 50, r: 10, t: 25, b: 20 }, legend: { orientation: "h", y: -0.12 }, uirevision: "keep",
                 xaxis: {} };
  const step = { shape: "hv" };
  Plotly.react("plot-voltage", [
    { x: h.t_s, y: h.v_max_pu, name: "highest V", line: step },
    { x: h.t_s, y: h.v_min_pu, name: "lowest V", line: step }],
    { ...base, title: { text: "feeder voltages (x: sim time, s)", font: { size: 12 } }, yaxis: axis("V (pu)"),
      shapes: [lo, hi].map((v) => ({ type: "line", xref: "paper", x0: 0, x1: 1, y0: v, y1: v,
                                     line: { dash: "dot", color: "#c0392b" } })) },
    SMALL);
  Plotly.react("plot-substation", [
    { x: h.t_s, y: h.q_substation_mvar, name: "Q substation (Mvar)", line: step },
    { x: h.t_s, y: h.p_substation_mw, name: "P substation (MW)", line: step },
    { x: h.t_s, y: h.losses_kw.map((x) => x === null ? null : x / 1000), name: "losses (MW)", line: step }],
    { ...base, title: { text: "substation and losses", font: { size: 12 } }, yaxis: axis("MW / Mvar") },
    SMALL);
  const plants = Object.keys(h).filter((k) => k.startsWith("q_mvar ")).slice(0, 10);
  Plotly.react("plot-q", plants.flatMap((k) => [
    { x: h.t_s, y: h[k], name: `Q bus ${k.split(" ")[1]}`, line: step },
    { x: h.t_s, y: h[`q_cmd_mvar ${k.split(" ")[1]}`], name: `Qcmd bus ${k.split(" ")[1]}`,
      line: { ...step, dash: "dot" } }]),
    { ...base, title: { text: "plants' Q and Qcmd" + (plants.length === 10 ? " (first 10)" : ""), font: { size: 12 } },
      yaxis: axis("Q (Mvar)") }, SMALL);
}

$("bus-find").addEventListener("click", () => selectBus($("bus-search").value));
$("bus-search").addEventListener("keydown", (event) => {
  if (event.key === "Enter") { selectBus($("bus-search").value); }
});
$("reset-zoom").addEventListener("click",
  () => Plotly.relayout("diagram", { "xaxis.autorange": true, "yaxis.autorange": true }));
connect();
