// The ispace status page: reads only the public API (/api/v1) and follows /events; logs in
// with the server's token where it has one.
"use strict";

const API = "/api/v1";
const COLOURS = ["#f0883e", "#58a6ff", "#3fb950", "#d2a8ff", "#f778ba", "#e3b341", "#56d4dd", "#ff7b72", "#a5d6ff", "#7ee787"];
const TRAIL_S = 10;

const state = { cameras: [], robots: new Map(), jobs: new Map(), arms: new Map(), connected: false, occupancy: null };
const ARM_HISTORY_S = 60;

// Mobile robots have numbers; onboard robots (their own camera) have names.
function colour(id) {
  if (typeof id === "number") return COLOURS[(id - 1) % COLOURS.length];
  let h = 0;
  for (const ch of String(id)) h = (h * 31 + ch.charCodeAt(0)) >>> 0;
  return COLOURS[h % COLOURS.length];
}
function robotKey(r) { return r.kind === "onboard" ? `onboard:${r.id}` : r.id; }
function fmt(v, digits = 3) { return Number.isFinite(v) ? v.toFixed(digits) : "–"; }

async function getJson(path) {
  const response = await fetch(API + path);
  if (!response.ok) throw new Error(path + ": HTTP " + response.status);
  return response.json();
}

// Camera geometry from the sensor.yaml keys: centre, viewing direction and half field of view.
function cameraGeometry(camera) {
  const t = camera.T_BS.data;
  const [w] = camera.resolution;
  const fu = camera.intrinsics[0];
  // Camera z axis in the world is the third column of the rotation.
  return { id: camera.id, x: t[3], y: t[7], z: t[11], dx: t[2], dy: t[6], halfFov: Math.atan(w / 2 / fu) };
}

function setConnection(ok, text) {
  state.connected = ok;
  const el = document.getElementById("connection");
  el.textContent = text;
  el.className = ok ? "good" : "bad";
}

// Manipulators: the latest joints (angles in degrees, the gap in mm; a variable the markers do
// not determine in that frame shows as such, never as a number) and their history.
function upsertArm(id, variables, frame) {
  let arm = state.arms.get(id);
  if (!arm) { arm = { id, variables, history: [] }; state.arms.set(id, arm); }
  if (variables) arm.variables = variables;
  if (!frame || !frame.theta) return;
  const last = arm.history[arm.history.length - 1];
  if (last && frame.timestamp_ns <= last.timestamp_ns) {
    if (frame.timestamp_ns < last.timestamp_ns) arm.history = [];
    else return;
  }
  arm.history.push(frame);
  const horizon = frame.timestamp_ns - ARM_HISTORY_S * 1e9;
  while (arm.history.length && arm.history[0].timestamp_ns < horizon) arm.history.shift();
}

function armValues(frame) { return [...frame.theta.map((t) => t * 180 / Math.PI), frame.gap * 1000]; }

function renderArms() {
  const box = document.getElementById("arms");
  const arms = [...state.arms.values()].filter((a) => a.history.length).sort((a, b) => a.id.localeCompare(b.id));
  document.getElementById("no-arms").hidden = arms.length > 0;
  box.replaceChildren(...arms.map((arm) => {
    const latest = arm.history[arm.history.length - 1];
    const names = arm.variables || [...latest.theta.map((_, i) => `theta${i + 1}`), "gap"];
    const values = armValues(latest);
    const div = document.createElement("div");
    div.className = "arm"; div.dataset.arm = arm.id;
    const cells = names.map((n, i) => {
      const unit = i < latest.theta.length ? "°" : " mm";
      const std = latest.std ? latest.std[i] : null;
      const scale = i < latest.theta.length ? 180 / Math.PI : 1000;
      const text = std === null ? `<span class="muted" title="not determined by the markers in this frame">not determined</span>`
        : `${fmt(values[i], 2)}${unit} <span class="muted">± ${fmt(std * scale, 2)}</span>`;
      return `<tr data-variable="${n}"><td><span class="swatch" style="background:${COLOURS[i % COLOURS.length]}"></span>${n}</td><td class="value">${text}</td></tr>`;
    }).join("");
    const flags = [latest.consistent === false ? "markers inconsistent" : "", latest.ambiguous ? "ambiguous (mirror fits)" : ""].filter(Boolean).join(", ");
    div.innerHTML = `<h3>${arm.id} <small class="muted">residual ${fmt(latest.residual_px, 2)} px${flags ? " · " + flags : ""}</small></h3>` +
      `<table><tbody>${cells}</tbody></table>`;
    div.appendChild(armPlot(arm, names.length));
    return div;
  }));
}

// History of every variable over the last minute, each scaled to its own range.
function armPlot(arm, count) {
  const canvas = document.createElement("canvas");
  canvas.width = 360; canvas.height = 120;
  const ctx = canvas.getContext("2d");
  const t0 = arm.history[0].timestamp_ns, t1 = arm.history[arm.history.length - 1].timestamp_ns;
  const span = Math.max(1, t1 - t0);
  for (let i = 0; i < count; i++) {
    const series = arm.history.map((f) => ({ t: f.timestamp_ns, v: armValues(f)[i], known: !f.std || f.std[i] !== null }));
    const vs = series.filter((p) => p.known).map((p) => p.v);
    if (!vs.length) continue;
    // Each variable on its own scale, but never narrower than 10 degrees (or mm), so that
    // noise of a fraction of a degree is not blown up to the full height.
    const mid = (Math.min(...vs) + Math.max(...vs)) / 2;
    const range = Math.max(Math.max(...vs) - Math.min(...vs), 10);
    const lo = mid - range / 2;
    ctx.strokeStyle = COLOURS[i % COLOURS.length]; ctx.beginPath();
    let drawing = false;
    for (const p of series) {
      const x = ((p.t - t0) / span) * (canvas.width - 4) + 2;
      const y = canvas.height - 4 - ((p.v - lo) / range) * (canvas.height - 8);
      // Undetermined stretches are gaps in the line, not a drawn value.
      if (!p.known) { drawing = false; continue; }
      drawing ? ctx.lineTo(x, y) : ctx.moveTo(x, y);
      drawing = true;
    }
    ctx.stroke();
  }
  return canvas;
}

function upsertRobot(r) {
  if (r.kind === "manipulator") { upsertArm(r.id, r.variables, r); return; }
  if (r.kind === "other") return; // drawn from the occupancy, which carries them too
  let robot = state.robots.get(robotKey(r));
  if (!robot) { robot = { trail: [] }; state.robots.set(robotKey(r), robot); }
  Object.assign(robot, r);
  // A jump of over a metre between two states is a restart (an onboard robot's map put
  // again, a demo lap), not a path: the trail starts over.
  const last = robot.trail[robot.trail.length - 1];
  if (last && Math.hypot(r.position[0] - last.x, r.position[1] - last.y) > 1.0) robot.trail = [];
  robot.trail.push({ t: r.timestamp_ns, x: r.position[0], y: r.position[1], speed: Math.hypot(r.velocity[0], r.velocity[1]) });
  const horizon = r.timestamp_ns - TRAIL_S * 1e9;
  while (robot.trail.length && (robot.trail[0].t < horizon || robot.trail[0].t > r.timestamp_ns)) robot.trail.shift();
}

function renderRobots() {
  const body = document.querySelector("#robots tbody");
  const rows = [...state.robots.values()].sort((a, b) =>
    (a.kind === "onboard") - (b.kind === "onboard") || String(a.id).localeCompare(String(b.id), undefined, { numeric: true }));
  document.getElementById("no-robots").hidden = rows.length > 0;
  body.replaceChildren(...rows.map((r) => {
    const tr = document.createElement("tr");
    tr.dataset.robot = r.id;
    tr.dataset.kind = r.kind || "mobile";
    const speed = Math.hypot(r.velocity[0], r.velocity[1], r.velocity[2]);
    const name = r.kind === "onboard" ? `${r.id} <small>(own camera)</small>` : r.id;
    tr.innerHTML = `<td><span class="swatch" style="background:${colour(r.id)}"></span>${name}</td>` +
      `<td class="x">${fmt(r.position[0])}</td><td class="y">${fmt(r.position[1])}</td><td>${fmt(r.position[2])}</td>` +
      `<td class="yaw">${headingText(r)}</td>` +
      `<td>${fmt(speed, 2)}</td><td>${fmt((r.angular_velocity || [0, 0, NaN])[2], 2)}</td><td></td>`;
    tr.lastElementChild.appendChild(sparkline(r.trail.map((p) => p.speed), colour(r.id)));
    return tr;
  }));
}

// Heading in degrees with its standard deviation; "?" marks a front not yet known (the
// robot has not driven along its axis: the heading may be off by 180 degrees).
function headingText(r) {
  if (r.yaw === undefined || !(r.yaw_sigma < Math.PI / 2)) return "–";
  const deg = ((r.yaw * 180 / Math.PI) % 360 + 540) % 360 - 180;
  const resolved = r.heading_resolved || r.kind === "onboard";
  return `${deg.toFixed(0)}° ±${(r.yaw_sigma * 180 / Math.PI).toFixed(0)}${resolved ? "" : " ?"}`;
}

function sparkline(values, stroke) {
  const canvas = document.createElement("canvas");
  canvas.width = 120; canvas.height = 24;
  const ctx = canvas.getContext("2d");
  const max = Math.max(0.1, ...values);
  ctx.strokeStyle = stroke; ctx.beginPath();
  values.forEach((v, i) => {
    const x = (i / Math.max(1, values.length - 1)) * canvas.width;
    const y = canvas.height - 2 - (v / max) * (canvas.height - 4);
    i ? ctx.lineTo(x, y) : ctx.moveTo(x, y);
  });
  ctx.stroke();
  return canvas;
}

function renderJobs() {
  const list = document.getElementById("jobs");
  const jobs = [...state.jobs.values()].sort((a, b) => b.created_ns - a.created_ns).slice(0, 10);
  document.getElementById("no-jobs").hidden = jobs.length > 0;
  list.replaceChildren(...jobs.map((j) => {
    const li = document.createElement("li");
    li.dataset.job = j.id;
    const total = Math.max(1, j.frames_total);
    let result = "";
    const truth = j.summary && j.summary.ground_truth;
    if (truth) result = ` · ${fmt(truth.position_rmse_xy_m * 1e3, 1)} mm XY, ${truth.id_switches} id switches`;
    if (j.error) result = ` · ${j.error}`;
    li.innerHTML = `<code>${j.id.slice(0, 16)}</code> <span class="state">${j.state}</span> ` +
      `<progress max="${total}" value="${j.frames_done}"></progress> ${j.frames_done}/${j.frames_total}${result}`;
    return li;
  }));
}

// One tile per camera: its latest live frame with the robots' regions outlined, reloaded
// when a live frame-set has been processed (at most 4 times a second).
const tiles = new Map();
function renderTiles() {
  const root = document.getElementById("tiles");
  for (const c of state.cameras) {
    if (tiles.has(c.id)) continue;
    const figure = document.createElement("figure");
    figure.dataset.camera = c.id;
    const img = document.createElement("img");
    img.alt = "latest frame of " + c.id;
    const caption = document.createElement("figcaption");
    caption.textContent = c.id + ": waiting for frames";
    figure.append(img, caption);
    root.appendChild(figure);
    const tile = { img, caption, loading: false, last: 0, used: null };
    img.onload = () => { tile.loading = false; figure.dataset.loaded = "true"; };
    img.onerror = () => { tile.loading = false; };
    tiles.set(c.id, tile);
  }
}

let occupancyLoading = false, occupancyLast = 0;
function refreshOccupancy() {
  const now = performance.now();
  if (occupancyLoading || now - occupancyLast < 250) return;
  occupancyLoading = true; occupancyLast = now;
  getJson("/occupancy").then((o) => { state.occupancy = o; render(); }).catch(() => {}).finally(() => { occupancyLoading = false; });
}

function refreshTiles(used) {
  const now = performance.now();
  refreshOccupancy();
  for (const [id, tile] of tiles) {
    tile.caption.textContent = id + (used.includes(id) ? ": in use" : ": left out of the last frame-set");
    tile.caption.className = used.includes(id) ? "good" : "bad";
    if (tile.loading || now - tile.last < 250) continue;
    tile.loading = true; tile.last = now;
    tile.img.src = `${API}/cameras/${encodeURIComponent(id)}/latest.jpg?t=${Date.now()}`;
  }
}

function renderCameras() {
  renderTiles();
  document.getElementById("cameras").replaceChildren(...state.cameras.map((c) => {
    const li = document.createElement("li");
    li.textContent = `${c.id}: at (${fmt(c.x, 2)}, ${fmt(c.y, 2)}, ${fmt(c.z, 2)}) m, field of view ${fmt(2 * c.halfFov * 180 / Math.PI, 0)}°`;
    return li;
  }));
}

// Semi-axes (m) and angle (rad) of the 1-sigma ellipse of the 2x2 covariance [[a, b], [b, d]].
function ellipse(a, b, d) {
  const mean = (a + d) / 2, spread = Math.hypot((a - d) / 2, b);
  return { major: Math.sqrt(Math.max(0, mean + spread)), minor: Math.sqrt(Math.max(0, mean - spread)), angle: 0.5 * Math.atan2(2 * b, a - d) };
}

function drawMap() {
  const canvas = document.getElementById("map");
  const ctx = canvas.getContext("2d");
  const points = state.cameras.map((c) => [c.x, c.y]);
  for (const r of state.robots.values()) points.push([r.position[0], r.position[1]]);
  if (!points.length) points.push([-3, -3], [3, 3]);
  const xs = points.map((p) => p[0]), ys = points.map((p) => p[1]);
  const pad = 0.5;
  const [x0, x1, y0, y1] = [Math.min(...xs) - pad, Math.max(...xs) + pad, Math.min(...ys) - pad, Math.max(...ys) + pad];
  const scale = Math.min(canvas.width / (x1 - x0), canvas.height / (y1 - y0));
  const px = (x) => (x - x0) * scale, py = (y) => canvas.height - (y - y0) * scale;
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  // Metre grid.
  ctx.strokeStyle = "#1f2a33"; ctx.lineWidth = 1;
  for (let x = Math.ceil(x0); x <= x1; x++) { ctx.beginPath(); ctx.moveTo(px(x), 0); ctx.lineTo(px(x), canvas.height); ctx.stroke(); }
  for (let y = Math.ceil(y0); y <= y1; y++) { ctx.beginPath(); ctx.moveTo(0, py(y)); ctx.lineTo(canvas.width, py(y)); ctx.stroke(); }
  // The carved floor (the grid's bounds) and the occupancy grid's floor projection.
  if (state.occupancy) {
    const o = state.occupancy;
    ctx.strokeStyle = "rgba(230,237,243,0.35)"; ctx.setLineDash([6, 4]);
    ctx.strokeRect(px(o.origin_m[0]), py(o.origin_m[1] + o.size[1] * o.cell_m), o.size[0] * o.cell_m * scale, o.size[1] * o.cell_m * scale);
    ctx.setLineDash([]);
    ctx.fillStyle = "rgba(230,237,243,0.25)";
    const side = Math.max(1, o.cell_m * scale);
    for (const [ix, iy] of o.cells) {
      ctx.fillRect(px(o.origin_m[0] + ix * o.cell_m), py(o.origin_m[1] + (iy + 1) * o.cell_m), side, side);
    }
  }
  // Objects that are no robots (people, furniture): their hull's footprint, in grey.
  if (state.occupancy && state.occupancy.others) {
    ctx.strokeStyle = "rgba(230,237,243,0.8)"; ctx.fillStyle = "rgba(230,237,243,0.15)";
    for (const o of state.occupancy.others) {
      const [ax, ay] = o.bbox_min, [bx, by] = o.bbox_max;
      ctx.fillRect(px(ax), py(by), (bx - ax) * scale, (by - ay) * scale);
      ctx.strokeRect(px(ax), py(by), (bx - ax) * scale, (by - ay) * scale);
      ctx.fillStyle = "#e6edf3"; ctx.font = "12px system-ui";
      ctx.fillText("other", px(bx) + 4, py(by) + 12);
      ctx.fillStyle = "rgba(230,237,243,0.15)";
    }
  }
  // Cameras and their fields of view (projected on the floor plane).
  for (const c of state.cameras) {
    const heading = Math.atan2(c.dy, c.dx), reach = 2.5;
    ctx.fillStyle = "rgba(88,166,255,0.08)"; ctx.strokeStyle = "rgba(88,166,255,0.5)";
    ctx.beginPath(); ctx.moveTo(px(c.x), py(c.y));
    ctx.lineTo(px(c.x + reach * Math.cos(heading - c.halfFov)), py(c.y + reach * Math.sin(heading - c.halfFov)));
    ctx.lineTo(px(c.x + reach * Math.cos(heading + c.halfFov)), py(c.y + reach * Math.sin(heading + c.halfFov)));
    ctx.closePath(); ctx.fill(); ctx.stroke();
    ctx.fillStyle = "#58a6ff"; ctx.beginPath(); ctx.arc(px(c.x), py(c.y), 5, 0, 2 * Math.PI); ctx.fill();
    ctx.fillText(c.id, px(c.x) + 7, py(c.y) - 7);
  }
  // Robots: trail, position uncertainty (2 sigma ellipse, at least 3 px), body, heading
  // arrow (dashed while the front is not known), velocity (1 s ahead), id.
  for (const r of state.robots.values()) {
    const col = colour(r.id);
    ctx.strokeStyle = col; ctx.globalAlpha = 0.5; ctx.beginPath();
    r.trail.forEach((p, i) => (i ? ctx.lineTo(px(p.x), py(p.y)) : ctx.moveTo(px(p.x), py(p.y))));
    ctx.stroke(); ctx.globalAlpha = 1;
    const [x, y] = r.position, [vx, vy] = r.velocity;
    if (r.position_covariance) {
      const [a, b, , c, d] = r.position_covariance;
      const e = ellipse(a, b, d);
      ctx.strokeStyle = col; ctx.beginPath();
      ctx.ellipse(px(x), py(y), Math.max(3, 2 * e.major * scale), Math.max(3, 2 * e.minor * scale), -e.angle, 0, 2 * Math.PI);
      ctx.stroke();
    }
    const onboard = r.kind === "onboard";
    ctx.fillStyle = col; ctx.beginPath();
    // A robot with its own camera is a square (its pose is the camera's), the others discs.
    if (onboard) { const h = Math.max(4, 0.12 * scale); ctx.rect(px(x) - h, py(y) - h, 2 * h, 2 * h); }
    else ctx.arc(px(x), py(y), Math.max(4, 0.2 * scale), 0, 2 * Math.PI);
    ctx.fill();
    if (r.yaw !== undefined && r.yaw_sigma < Math.PI / 2) {
      const reach = 0.35;
      // The heading's 2-sigma wedge, then the arrow.
      if (onboard) {
        ctx.fillStyle = col; ctx.globalAlpha = 0.25; ctx.beginPath(); ctx.moveTo(px(x), py(y));
        const spread = Math.min(Math.PI / 2, 2 * r.yaw_sigma);
        for (let k = 0; k <= 8; k++) {
          const a = r.yaw - spread + (2 * spread * k) / 8;
          ctx.lineTo(px(x + reach * Math.cos(a)), py(y + reach * Math.sin(a)));
        }
        ctx.closePath(); ctx.fill(); ctx.globalAlpha = 1;
      }
      ctx.strokeStyle = col; ctx.lineWidth = 3; ctx.setLineDash(r.heading_resolved || onboard ? [] : [4, 3]);
      ctx.beginPath(); ctx.moveTo(px(x), py(y));
      ctx.lineTo(px(x + reach * Math.cos(r.yaw)), py(y + reach * Math.sin(r.yaw))); ctx.stroke();
      ctx.setLineDash([]);
    }
    ctx.strokeStyle = "#e6edf3"; ctx.lineWidth = 2; ctx.beginPath(); ctx.moveTo(px(x), py(y)); ctx.lineTo(px(x + vx), py(y + vy)); ctx.stroke();
    ctx.lineWidth = 1; ctx.fillStyle = "#e6edf3"; ctx.font = "bold 13px system-ui";
    ctx.fillText(String(r.id), px(x) + 0.22 * scale, py(y) - 0.22 * scale);
  }
}

let frameRequested = false;
function render() {
  if (frameRequested) return;
  frameRequested = true;
  requestAnimationFrame(() => { frameRequested = false; renderRobots(); renderArms(); renderJobs(); drawMap(); });
}

async function loadSnapshot() {
  try {
    const cameras = await getJson("/cameras");
    state.cameras = cameras.cameras.map(cameraGeometry);
  } catch (e) { state.cameras = []; }
  renderCameras();
  try {
    const robots = await getJson("/robots");
    // A track that ended is no longer listed: drop it here too.
    const listed = new Set(robots.filter((r) => r.kind === "mobile" || r.kind === "onboard").map(robotKey));
    for (const id of [...state.robots.keys()]) if (!listed.has(id)) state.robots.delete(id);
    for (const r of robots) upsertRobot(r);
  } catch (e) { /* shown by the connection state */ }
  try { for (const j of await getJson("/sequences")) state.jobs.set(j.id, j); } catch (e) { /* idem */ }
  try {
    for (const a of await getJson("/manipulators")) {
      const known = state.arms.get(a.id);
      if (!known || !known.history.length) {
        upsertArm(a.id, a.variables, null);
        for (const f of await getJson(`/manipulators/${encodeURIComponent(a.id)}/joints`)) upsertArm(a.id, a.variables, f);
      }
    }
  } catch (e) { /* idem */ }
  await refreshLive();
  render();
}

// The live path's state and figures (GET /live): arrival rate, the share of frame-sets the
// greedy loop refined (the rest were located by their hulls: no time), latency from a
// frame-set's arrival to its result.
async function refreshLive() {
  try {
    const live = await getJson("/live");
    let text = live.state === "training" ? `live: learning the background ${live.have}/${live.need}` : `live: ${live.state}`;
    const s = live.stats;
    if (s && s.located > 0) {
      const refined = s.refined_fraction == null ? "" : ` · ${Math.round(100 * s.refined_fraction)} % refined`;
      const latency = s.latency_ms && s.latency_ms.p50 != null ? ` · latency p50 ${Math.round(s.latency_ms.p50)} ms, p95 ${Math.round(s.latency_ms.p95)} ms` : "";
      text += ` · ${s.arrival_hz.toFixed(1)} Hz in${refined}${latency}`;
      if (s.skipped > 1) text += ` · ${s.skipped} unanswered`;
    }
    // Cameras posting their own frames: each one's rate, and its late and missing frames.
    if (live.sync && live.sync.cameras) {
      const cams = Object.entries(live.sync.cameras).map(([id, c]) => {
        const rate = c.arrival_hz == null ? "–" : c.arrival_hz.toFixed(1);
        const trouble = (c.late || c.missing) ? ` (${c.late} late, ${c.missing} missing)` : "";
        return `${id} ${rate} Hz${trouble}`;
      });
      const spread = live.sync.spread_ms ? ` · spread ≤ ${live.sync.spread_ms.max.toFixed(1)} ms` : "";
      text += ` · ${cams.join(", ")}${spread}`;
    }
    document.getElementById("live").textContent = text;
  } catch (e) { /* shown by the connection state */ }
}
setInterval(refreshLive, 2000);

function connect() {
  // EventSource reconnects by itself; the page only reports the state.
  const events = new EventSource(API + "/events");
  events.onopen = () => { setConnection(true, "connected"); loadSnapshot(); };
  events.onerror = () => setConnection(false, "server unreachable: retrying…");
  events.addEventListener("robot", (e) => { upsertRobot(JSON.parse(e.data)); render(); });
  events.addEventListener("job", (e) => { const j = JSON.parse(e.data); state.jobs.set(j.id, j); render(); });
  events.addEventListener("frame", (e) => refreshTiles(JSON.parse(e.data).cameras_used));
  events.addEventListener("manipulator", (e) => { const f = JSON.parse(e.data); upsertArm(f.id, null, f); render(); });
  events.addEventListener("onboard", (e) => { upsertRobot(JSON.parse(e.data)); render(); });
}

// A server with a token answers 401 until the page logs in: the login sets an HttpOnly
// session cookie that the fetches, the camera images and the event stream then carry.
function showLogin() {
  setConnection(false, "log in to see the space");
  const form = document.getElementById("login");
  form.hidden = false;
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    const token = document.getElementById("login-token").value;
    const response = await fetch(API + "/login", {
      method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify({ token }),
    }).catch(() => null);
    if (response && response.ok) { location.reload(); return; }
    document.getElementById("login-error").textContent = !response ? "server unreachable"
      : response.status === 429 ? "too many refused tokens: wait a minute" : "not this server's token";
  });
}

async function start() {
  const probe = await fetch(API + "/robots").catch(() => null);
  if (probe && probe.status === 401) { showLogin(); return; }
  loadSnapshot().catch(() => setConnection(false, "server unreachable"));
  connect();
  setInterval(() => { if (state.connected) loadSnapshot(); }, 5000);
}
start();
