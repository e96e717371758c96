// The ground station page: draws what /live says, sends the operator's requests back.
// Plain JavaScript, no build step. window.gcs exposes the page's picture to tests.
"use strict";

const LIVENESS_TIMEOUT_S = 3.0; // a service with no status heartbeat for this long is down
const TRAIL_SPACING_M = 0.5;

const gcs = {
  world: null,
  state: null,
  mode: null,
  trail: [],
  trajectory: null,
  plan: null,
  goal: null,
  services: {},
  camera: { count: 0, stamp_s: null }, // pictures shown, the latest one's stamp
  noGoAreas: [],     // the operator's no-go boxes (min_m, max_m), as the ground station keeps them
  noGoCorner: null,  // the first corner of a no-go area being drawn (two clicks)
  isDrawingNoGo: false,
  isMissionActive: false,
  objects: null,     // perception's latest tracks of moving objects, with their predictions
  plots: newPlots(),  // the running mission's altitude, speed, battery, tracking error over time
  vehicles: [],      // the vehicles on the bus: {vehicle_id, services, is_served}
  servedVehicle: "", // the one this ground station serves
  vehicle: "",       // the one the operator picked: requests name it ("" = the served one)
  rc: null,          // the RC gateway's latest RcInput: the page's remote as the vehicle has it
  remote: { keys: new Set(), sticks: null, sent: 0, gamepad: null, keyDownWall_ms: null },
  received: {},      // messages per kind, for the rate measurement
  latencies_s: [],   // bus stamp (when it is wall time) to page, for the latency measurement
  socket: null,
};
window.gcs = gcs;

const PLOT_PERIOD_S = 0.5;   // one plot point per this much state time
const PLOT_POINTS = 7200;    // an hour of a mission at that period; older points are dropped
const ACTIVE_MISSION_STATES = ["driving", "returning", "landing"];
// span: the least range of the vertical axis, so that centimetres of noise do not fill it.
const PLOTS = [
  { series: "altitude_m", canvas: "plot-altitude", label: "altitude (m)", color: "#ef6c00", span: 5 },
  { series: "speed_m_s", canvas: "plot-speed", label: "speed (m/s)", color: "#1565c0", span: 2 },
  { series: "battery_percent", canvas: "plot-battery", label: "battery (%)", color: "#2e7d32", span: 100 },
  { series: "tracking_error_m", canvas: "plot-tracking", label: "distance to the trajectory (m)", color: "#c62828", span: 1 },
];

function newPlots() {
  return { t_s: [], altitude_m: [], speed_m_s: [], battery_percent: [], tracking_error_m: [] };
}

const canvas = document.getElementById("map");
const context = canvas.getContext("2d");
const profile = document.getElementById("profile");
const profileContext = profile.getContext("2d");
const MARGIN_PX = 10;
let needsDrawing = false;
let needsPlotting = false;

function scale() {
  const [width, height] = gcs.world.size_m;
  return Math.min((canvas.width - 2 * MARGIN_PX) / width, (canvas.height - 2 * MARGIN_PX) / height);
}

// World (ENU, m) to canvas pixels: x to the right, y up.
function toCanvas(x, y) {
  const s = scale();
  return [MARGIN_PX + x * s, canvas.height - MARGIN_PX - y * s];
}

function toWorld(px, py) {
  const s = scale();
  return [(px - MARGIN_PX) / s, (canvas.height - MARGIN_PX - py) / s];
}
gcs.toCanvas = toCanvas;

function drawShape(shape, fill, stroke, label) {
  context.fillStyle = fill;
  context.strokeStyle = stroke;
  if (shape.type === "box") {
    const [x0, y0] = toCanvas(shape.min_m[0], shape.max_m[1]);
    const [x1, y1] = toCanvas(shape.max_m[0], shape.min_m[1]);
    context.fillRect(x0, y0, x1 - x0, y1 - y0);
    context.strokeRect(x0, y0, x1 - x0, y1 - y0);
  } else {
    const [cx, cy] = toCanvas(shape.center_m[0], shape.center_m[1]);
    context.beginPath();
    context.arc(cx, cy, shape.radius_m * scale(), 0, 2 * Math.PI);
    context.fill();
    context.stroke();
  }
  if (label) {
    const [lx, ly] = shape.type === "box"
      ? toCanvas((shape.min_m[0] + shape.max_m[0]) / 2, (shape.min_m[1] + shape.max_m[1]) / 2)
      : toCanvas(shape.center_m[0], shape.center_m[1]);
    context.fillStyle = "#fff";
    context.font = "12px sans-serif";
    context.textAlign = "center";
    context.fillText(label, lx, ly + 4);
  }
}

function shapeHeight(shape) {
  return shape.type === "box" ? shape.max_m[2] : shape.height_m;
}

function drawLine(points, color, width, dash) {
  if (points.length < 2) return;
  context.strokeStyle = color;
  context.lineWidth = width;
  context.setLineDash(dash || []);
  context.beginPath();
  points.forEach(([x, y], index) => {
    const [px, py] = toCanvas(x, y);
    if (index === 0) context.moveTo(px, py); else context.lineTo(px, py);
  });
  context.stroke();
  context.setLineDash([]);
  context.lineWidth = 1;
}

function drawMarker(point, color, label) {
  const [px, py] = toCanvas(point[0], point[1]);
  context.fillStyle = color;
  context.beginPath();
  context.arc(px, py, 5, 0, 2 * Math.PI);
  context.fill();
  if (label) {
    context.font = "11px sans-serif";
    context.textAlign = "left";
    context.fillText(label, px + 7, py - 5);
  }
}

function drawVehicle(state) {
  const [px, py] = toCanvas(state.position_m[0], state.position_m[1]);
  const yaw = state.yaw_rad; // ENU: from east, counter-clockwise; the canvas's y points down
  context.save();
  context.translate(px, py);
  context.rotate(-yaw);
  context.fillStyle = state.is_airborne ? "#ef6c00" : "#000";
  context.beginPath();
  context.moveTo(12, 0);
  context.lineTo(-8, 7);
  context.lineTo(-8, -7);
  context.closePath();
  context.fill();
  context.restore();
}

// A tracked moving object: where it is (its size), where it is predicted to be (the dashed
// line through the predicted centres, the last sphere's radius as a ring), kind and intent.
function drawTrack(track) {
  const color = "#6a1b9a";
  const s = scale();
  drawLine([track.position_m, ...track.predictions.map((p) => p.position_m)], color, 1.5, [4, 3]);
  const last = track.predictions[track.predictions.length - 1];
  const [lx, ly] = toCanvas(last.position_m[0], last.position_m[1]);
  context.strokeStyle = color;
  context.beginPath();
  context.arc(lx, ly, Math.max(2, last.radius_m * s), 0, 2 * Math.PI);
  context.stroke();
  const [px, py] = toCanvas(track.position_m[0], track.position_m[1]);
  context.fillStyle = color;
  context.beginPath();
  context.arc(px, py, Math.max(3, track.radius_m * s), 0, 2 * Math.PI);
  context.fill();
  context.font = "11px sans-serif";
  context.textAlign = "left";
  context.fillText(`${track.kind} ${track.intent}`, px + 6, py + 12);
}

function draw() {
  needsDrawing = false;
  if (!gcs.world) return;
  context.clearRect(0, 0, canvas.width, canvas.height);
  const [width, height] = gcs.world.size_m;
  const [wx0, wy0] = toCanvas(0, height);
  const [wx1, wy1] = toCanvas(width, 0);
  context.fillStyle = "#c5d6a8";
  context.fillRect(wx0, wy0, wx1 - wx0, wy1 - wy0);
  for (const shape of gcs.world.no_drive) drawShape(shape, "#64b5f6", "#1e88e5");
  for (const shape of gcs.world.obstacles) {
    drawShape(shape, "#607d8b", "#37474f", `${shapeHeight(shape).toFixed(0)} m`);
  }
  for (const shape of gcs.world.no_fly) drawShape(shape, "rgba(229,57,53,0.25)", "#e53935", "no-fly");
  for (const area of gcs.noGoAreas) {
    drawShape({ type: "box", min_m: area.min_m, max_m: area.max_m }, "rgba(183,28,28,0.35)", "#b71c1c", "no-go");
  }
  if (gcs.noGoCorner) drawMarker(gcs.noGoCorner, "#b71c1c", "no-go corner");
  if (gcs.plan) {
    for (const segment of gcs.plan.segments) {
      drawLine(segment.points_m, segment.mode === "fly" ? "#f9a825" : "#43a047", 3, [8, 5]);
    }
    for (const point of gcs.plan.takeoff_points_m) drawMarker(point, "#f9a825", "take-off");
    for (const point of gcs.plan.landing_points_m) drawMarker(point, "#f9a825", "landing");
  }
  if (gcs.trajectory) {
    const samples = gcs.trajectory.trajectory.samples;
    drawLine(samples.map((sample) => sample.position_m), "#1565c0", 3);
  }
  drawLine(gcs.trail, "#000", 1.5);
  if (gcs.objects) for (const track of gcs.objects.tracks) drawTrack(track);
  if (gcs.goal) drawMarker(gcs.goal, "#c62828", "goal");
  if (gcs.state) drawVehicle(gcs.state);
  drawProfile();
  if (needsPlotting) drawPlots();
}

// The side view from the south: east (the top view's x scale) against altitude.
function toProfile(x, z) {
  const height = Math.max(gcs.world.size_m[2], 1);
  return [MARGIN_PX + x * scale(), profile.height - MARGIN_PX - (z / height) * (profile.height - 2 * MARGIN_PX)];
}

function drawProfileLine(points, color, width, dash) {
  if (points.length < 2) return;
  profileContext.strokeStyle = color;
  profileContext.lineWidth = width;
  profileContext.setLineDash(dash || []);
  profileContext.beginPath();
  points.forEach(([x, , z], index) => {
    const [px, pz] = toProfile(x, z);
    if (index === 0) profileContext.moveTo(px, pz); else profileContext.lineTo(px, pz);
  });
  profileContext.stroke();
  profileContext.setLineDash([]);
  profileContext.lineWidth = 1;
}

function drawProfile() {
  profileContext.clearRect(0, 0, profile.width, profile.height);
  const [ground0, groundZ] = toProfile(0, 0);
  const [ground1] = toProfile(gcs.world.size_m[0], 0);
  profileContext.fillStyle = "#8d6e63";
  profileContext.fillRect(ground0, groundZ, ground1 - ground0, 2);
  for (const shape of gcs.world.no_drive) {
    const [x0] = toProfile(shape.type === "box" ? shape.min_m[0] : shape.center_m[0] - shape.radius_m, 0);
    const [x1] = toProfile(shape.type === "box" ? shape.max_m[0] : shape.center_m[0] + shape.radius_m, 0);
    profileContext.fillStyle = "#64b5f6";
    profileContext.fillRect(x0, groundZ - 3, x1 - x0, 5);
  }
  for (const shape of gcs.world.obstacles) {
    const low = shape.type === "box" ? shape.min_m[0] : shape.center_m[0] - shape.radius_m;
    const high = shape.type === "box" ? shape.max_m[0] : shape.center_m[0] + shape.radius_m;
    const [x0, top] = toProfile(low, shapeHeight(shape));
    const [x1] = toProfile(high, 0);
    profileContext.fillStyle = "rgba(96,125,139,0.6)";
    profileContext.fillRect(x0, top, x1 - x0, groundZ - top);
  }
  if (gcs.plan) {
    for (const segment of gcs.plan.segments) drawProfileLine(segment.points_m, "#43a047", 2, [8, 5]);
  }
  if (gcs.trajectory) {
    drawProfileLine(gcs.trajectory.trajectory.samples.map((sample) => sample.position_m), "#1565c0", 3);
  }
  drawProfileLine(gcs.trail, "#000", 1.5);
  if (gcs.state) {
    const [px, pz] = toProfile(gcs.state.position_m[0], gcs.state.position_m[2]);
    profileContext.fillStyle = gcs.state.is_airborne ? "#ef6c00" : "#000";
    profileContext.beginPath();
    profileContext.arc(px, pz, 5, 0, 2 * Math.PI);
    profileContext.fill();
  }
}

function requestDrawing() {
  if (!needsDrawing) {
    needsDrawing = true;
    requestAnimationFrame(draw);
  }
}

function text(id, value) {
  document.getElementById(id).textContent = value;
}

function showState(state) {
  gcs.state = state;
  const last = gcs.trail[gcs.trail.length - 1];
  const position = state.position_m;
  if (!last || Math.hypot(position[0] - last[0], position[1] - last[1], position[2] - last[2]) >= TRAIL_SPACING_M) {
    gcs.trail.push(position);
  }
  const speed = Math.hypot(...state.velocity_m_s);
  recordPlots(state, speed);
  text("position", position.map((value) => value.toFixed(1)).join(", "));
  text("speed", speed.toFixed(1));
  text("altitude", position[2].toFixed(1));
  text("battery", `${(100 * state.battery_fraction).toFixed(0)} %`);
  requestDrawing();
}

// The distance (m) from a point to the nearest point of a polyline (the committed trajectory).
function distanceToPolyline(point, points) {
  let best = Infinity;
  for (let index = 0; index + 1 < points.length; index++) {
    const a = points[index];
    const b = points[index + 1];
    const ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    const length2 = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2];
    const along = length2 > 0
      ? Math.max(0, Math.min(1, ((point[0] - a[0]) * ab[0] + (point[1] - a[1]) * ab[1] + (point[2] - a[2]) * ab[2]) / length2))
      : 0;
    best = Math.min(best, Math.hypot(point[0] - a[0] - along * ab[0], point[1] - a[1] - along * ab[1], point[2] - a[2] - along * ab[2]));
  }
  return points.length === 1 ? Math.hypot(point[0] - points[0][0], point[1] - points[0][1], point[2] - points[0][2]) : best;
}

// While a mission runs, a point per PLOT_PERIOD_S of state time.
function recordPlots(state, speed) {
  if (!gcs.isMissionActive) return;
  const plots = gcs.plots;
  const last = plots.t_s[plots.t_s.length - 1];
  if (last !== undefined && state.stamp_s - last < PLOT_PERIOD_S && state.stamp_s >= last) return;
  const trajectory = gcs.trajectory ? gcs.trajectory.trajectory.samples.map((sample) => sample.position_m) : [];
  plots.t_s.push(state.stamp_s);
  plots.altitude_m.push(state.position_m[2]);
  plots.speed_m_s.push(speed);
  plots.battery_percent.push(100 * state.battery_fraction);
  plots.tracking_error_m.push(trajectory.length ? distanceToPolyline(state.position_m, trajectory) : null);
  if (plots.t_s.length > PLOT_POINTS) for (const series of Object.values(plots)) series.shift();
  needsPlotting = true;
}

function drawPlots() {
  needsPlotting = false;
  const times = gcs.plots.t_s;
  for (const plot of PLOTS) {
    const element = document.getElementById(plot.canvas);
    const plotContext = element.getContext("2d");
    const values = gcs.plots[plot.series];
    plotContext.clearRect(0, 0, element.width, element.height);
    const known = values.filter((value) => value !== null);
    const latest = known.length ? known[known.length - 1].toFixed(1) : "–";
    plotContext.fillStyle = "#333";
    plotContext.font = "11px sans-serif";
    plotContext.textAlign = "left";
    plotContext.fillText(`${plot.label}: ${latest}`, 4, 12);
    if (known.length < 2) continue;
    const low = Math.min(0, ...known);
    const high = Math.max(...known, low + plot.span);
    const t0 = times[0];
    const span = Math.max(times[times.length - 1] - t0, 1e-6);
    const top = 16;
    const bottom = element.height - 4;
    plotContext.fillText(high.toFixed(1), element.width - 34, top + 8);
    plotContext.fillText(`${span.toFixed(0)} s`, element.width - 34, bottom - 2);
    plotContext.strokeStyle = plot.color;
    plotContext.lineWidth = 1.5;
    plotContext.beginPath();
    let isDrawing = false;
    values.forEach((value, index) => {
      if (value === null) { isDrawing = false; return; }
      const px = 4 + ((times[index] - t0) / span) * (element.width - 42);
      const py = bottom - ((value - low) / (high - low)) * (bottom - top);
      if (isDrawing) plotContext.lineTo(px, py); else plotContext.moveTo(px, py);
      isDrawing = true;
    });
    plotContext.stroke();
  }
}

function showMode(status) {
  gcs.mode = status;
  text("mode", status.mode + (status.is_failsafe_latched ? " (failsafe latched)" : ""));
  text("phase", status.phase);
  for (const button of document.querySelectorAll("button.mode")) {
    button.classList.toggle("active", button.dataset.mode === status.mode);
  }
}

function showMission(status) {
  const isActive = ACTIVE_MISSION_STATES.includes(status.state);
  if (isActive && !gcs.isMissionActive) {
    gcs.plots = newPlots(); // a mission starts: its own plots (a re-plan keeps them)
    needsPlotting = true;
  }
  gcs.isMissionActive = isActive;
  const leg = status.leg_count ? ` leg ${status.leg_index + 1}/${status.leg_count}` : "";
  text("mission", `${status.mission_id || "–"} ${status.state}${leg}`);
}

function showPlan(plan) {
  gcs.plan = plan;
  const length = plan.length_m.drive_m + plan.length_m.fly_m;
  text(
    "plan-summary",
    `plan: ${length.toFixed(0)} m (drive ${plan.length_m.drive_m.toFixed(0)} m, fly ` +
      `${plan.length_m.fly_m.toFixed(0)} m), ${plan.duration_s.toFixed(0)} s, ` +
      `${(plan.energy_j / 1000).toFixed(0)} kJ, ${plan.takeoff_points_m.length} take-off(s)`,
  );
  if (gcs.goal) text("goal", `goal ${gcs.goal[0].toFixed(1)}, ${gcs.goal[1].toFixed(1)} m`);
  document.getElementById("send-mission").disabled = !gcs.goal;
  requestDrawing();
}

const IMAGE_TYPES = { jpeg: "image/jpeg", png: "image/png" };

function showCameraImage(image) {
  document.getElementById("camera").src = `data:${IMAGE_TYPES[image.encoding]};base64,${image.data}`;
  gcs.camera = { count: gcs.camera.count + 1, stamp_s: image.stamp_s };
  const heading = (image.yaw_rad * 180 / Math.PI).toFixed(0);
  text("camera-stamp", `t = ${image.stamp_s.toFixed(1)} s, heading ${heading}°, ${image.width_px}x${image.height_px} ${image.encoding}`);
}

function showService(summary) {
  gcs.services[summary.service] = { ...summary, received_s: performance.now() / 1000 };
  showServices();
}

function showServices() {
  const table = document.getElementById("services");
  const now = performance.now() / 1000;
  const rows = Object.keys(gcs.services).sort().map((name) => {
    const service = gcs.services[name];
    const isAlive = now - service.received_s < LIVENESS_TIMEOUT_S;
    const state = isAlive ? service.state : "silent";
    const row = document.createElement("tr");
    row.dataset.service = name;
    const nameCell = document.createElement("th");
    nameCell.textContent = name;
    const stateCell = document.createElement("td");
    stateCell.textContent = state;
    stateCell.className = isAlive && service.state === "ok" ? "good" : "bad";
    stateCell.title = service.detail;
    row.append(nameCell, stateCell);
    return row;
  });
  table.replaceChildren(...rows);
}

function logEvent(entry) {
  const item = document.createElement("li");
  item.textContent = `${entry.source}: ${entry.detail}`;
  if (entry.is_alarm) item.className = "alarm";
  const list = document.getElementById("events");
  list.prepend(item);
  while (list.children.length > 200) list.lastChild.remove();
}

const handlers = {
  snapshot(data) {
    gcs.world = data.world;
    gcs.trail = data.trail_m;
    gcs.trajectory = data.trajectory;
    if (data.state) showState(data.state);
    if (data.mode) showMode(data.mode);
    if (data.mission_status) showMission(data.mission_status);
    if (data.plan) showPlan(data.plan);
    if (data.camera_image) showCameraImage(data.camera_image);
    gcs.noGoAreas = data.no_go_areas;
    gcs.objects = data.objects;
    document.getElementById("events").replaceChildren();
    data.events.forEach(logEvent);
    data.services.forEach(showService);
    showVehicles(data.vehicles);
    if (data.rc) showRc(data.rc);
    requestDrawing();
  },
  vehicles: showVehicles,
  rc: showRc,
  state(data) {
    showState(data);
    // Tests stamp their states with wall time (s): the age at arrival is the bus-to-page latency.
    const age_s = Date.now() / 1000 - data.stamp_s;
    if (age_s >= 0 && age_s < 60) gcs.latencies_s.push(age_s);
  },
  mode: showMode,
  mode_answer(data) {
    const answer = document.getElementById("gate-answer");
    answer.textContent = `${data.requested}: ${data.granted ? "granted" : "refused"} (${data.reason})`;
    answer.className = data.granted ? "good" : "bad";
  },
  trajectory(data) {
    gcs.trajectory = data;
    requestDrawing();
  },
  mission_status: showMission,
  camera_image: showCameraImage,
  objects(data) {
    gcs.objects = data;
    requestDrawing();
  },
  no_go_areas(data) {
    gcs.noGoAreas = data;
    text("no-go-summary", data.length ? `${data.length} no-go area(s)` : "no no-go areas");
    requestDrawing();
  },
  plan: showPlan,
  mission_reply(data) {
    const reply = document.getElementById("mission-reply");
    reply.textContent = `${data.mission_id}: ${data.accepted ? "accepted" : "refused"} ${data.detail}`;
    reply.className = data.accepted ? "good" : "bad";
  },
  service: showService,
  event: logEvent,
  error(data) {
    logEvent({ source: "error", detail: data.detail, is_alarm: true });
    if (data.detail.startsWith("no-go")) text("no-go-summary", data.detail);
    if (data.detail.includes("this ground station serves")) text("gate-answer", data.detail);
  },
};

// Every request names the picked vehicle; the ground station refuses one it does not serve.
function send(request) {
  if (gcs.socket && gcs.socket.readyState === WebSocket.OPEN) {
    gcs.socket.send(JSON.stringify({ ...request, vehicle: gcs.vehicle }));
  }
}

// The vehicle picker: the vehicles whose services hold liveliness tokens on the bus.
function showVehicles(data) {
  gcs.vehicles = data.vehicles;
  gcs.servedVehicle = data.served;
  if (!gcs.vehicle) gcs.vehicle = data.served;
  const picker = document.getElementById("vehicle-picker");
  const options = data.vehicles.map((vehicle) => {
    const option = document.createElement("option");
    option.value = vehicle.vehicle_id;
    const served = vehicle.is_served ? "" : ", not served here";
    option.textContent = `${vehicle.vehicle_id} (${vehicle.services.length} services${served})`;
    option.selected = vehicle.vehicle_id === gcs.vehicle;
    return option;
  });
  picker.replaceChildren(...options);
  showVehicleNote();
}

function showVehicleNote() {
  const note = document.getElementById("vehicle-note");
  const isServed = gcs.vehicle === gcs.servedVehicle;
  note.textContent = isServed
    ? `view, mission and mode act on ${gcs.vehicle}`
    : `this ground station serves ${gcs.servedVehicle}: ${gcs.vehicle}'s requests are refused`;
  note.className = isServed ? "" : "bad";
}

document.getElementById("vehicle-picker").addEventListener("change", (event) => {
  gcs.vehicle = event.target.value;
  showVehicleNote();
});

function showRc(data) {
  gcs.rc = data;
  const sticks = `throttle ${data.throttle.toFixed(2)} brake ${data.brake.toFixed(2)} steering ${data.steering.toFixed(2)}`;
  const state = data.is_signal_ok ? "ok" : `lost (${data.loss_reason})`;
  text("rc-input", `RC ${state}, from ${data.source}: ${sticks}`);
  document.getElementById("rc-input").className = data.is_signal_ok ? "good" : "bad";
}

// The page as a stand-in remote, in manual only: the keys held and a gamepad's axes (the
// Gamepad API's standard mapping, Mode 2) are sent as sticks every REMOTE_PERIOD_MS and at
// once on every key change. A key released centres its stick; a page that stops sending
// (closed, hidden, disconnected) stops the RC stream, which the RC gateway reports as loss.
const REMOTE_PERIOD_MS = 50;
const PAD_DEAD_BAND = 0.08;
const KEY_STICKS = {
  ground: { w: ["throttle", 1], s: ["brake", 1], a: ["steering", -1], d: ["steering", 1] },
  air: {
    w: ["climb", 1], s: ["climb", -1], i: ["pitch", 1], k: ["pitch", -1],
    j: ["roll", -1], l: ["roll", 1], u: ["yaw", -1], o: ["yaw", 1],
  },
};

function flightPosition() {
  return gcs.state && gcs.state.is_airborne ? "air" : "ground";
}

function isManual() {
  return Boolean(gcs.mode && gcs.mode.mode === "manual");
}

function clampStick(value) {
  return Math.max(-1, Math.min(1, value));
}

function padSticks(flight, sticks) {
  const pads = navigator.getGamepads ? [...navigator.getGamepads()].filter((pad) => pad && pad.connected) : [];
  const pad = pads.find((candidate) => candidate.axes.length >= 4);
  gcs.remote.gamepad = pad ? pad.id : null;
  if (!pad) return;
  // Standard mapping: axes 0/1 left stick x/y, 2/3 right stick x/y; up is negative.
  const [lx, ly, rx, ry] = pad.axes.slice(0, 4).map((v) => (Math.abs(v) < PAD_DEAD_BAND ? 0 : clampStick(v)));
  if (flight === "ground") {
    Object.assign(sticks, { throttle: Math.max(-ly, 0), brake: Math.max(ly, 0), steering: rx });
  } else {
    Object.assign(sticks, { climb: -ly, yaw: lx, roll: rx, pitch: -ry });
  }
}

function currentSticks(flight) {
  const sticks = { throttle: 0, brake: 0, steering: 0, roll: 0, pitch: 0, yaw: 0, climb: 0 };
  padSticks(flight, sticks);
  const keyed = {};
  for (const key of gcs.remote.keys) {
    const binding = KEY_STICKS[flight][key];
    if (binding) keyed[binding[0]] = (keyed[binding[0]] || 0) + binding[1];
  }
  for (const [name, value] of Object.entries(keyed)) sticks[name] = clampStick(value);
  return sticks;
}

function sendSticks() {
  if (!isManual() || document.hidden) {
    if (gcs.remote.sticks !== null) {
      gcs.remote.sticks = null;
      text("remote-sticks", "not driving (manual only)");
    }
    return;
  }
  const flight = flightPosition();
  const sticks = currentSticks(flight);
  send({ request: "sticks", flight, ...sticks });
  gcs.remote.sticks = sticks;
  gcs.remote.sent += 1;
  const names = flight === "ground" ? ["throttle", "brake", "steering"] : ["roll", "pitch", "yaw", "climb"];
  const shown = names.map((name) => `${name} ${sticks[name].toFixed(2)}`).join(" ");
  const pad = gcs.remote.gamepad ? `, gamepad ${gcs.remote.gamepad}` : "";
  text("remote-sticks", `driving (${flight}${pad}): ${shown}`);
}

function isBoundKey(key) {
  return key in KEY_STICKS.ground || key in KEY_STICKS.air;
}

window.addEventListener("keydown", (event) => {
  const key = event.key.toLowerCase();
  if (!isBoundKey(key) || event.target.closest("input, select, textarea")) return;
  if (!gcs.remote.keys.has(key)) {
    gcs.remote.keys.add(key);
    gcs.remote.keyDownWall_ms = performance.timeOrigin + performance.now();
    sendSticks();
  }
});

window.addEventListener("keyup", (event) => {
  if (gcs.remote.keys.delete(event.key.toLowerCase())) sendSticks();
});

// Keys held as the page loses the focus never report their release: centre them.
window.addEventListener("blur", () => {
  gcs.remote.keys.clear();
  sendSticks();
});

function connect() {
  const socket = new WebSocket(`ws://${location.host}/live`);
  gcs.socket = socket;
  socket.onopen = () => {
    text("link", "connected");
    document.getElementById("link").className = "good";
  };
  socket.onmessage = (event) => {
    const message = JSON.parse(event.data);
    gcs.received[message.kind] = (gcs.received[message.kind] || 0) + 1;
    const handler = handlers[message.kind];
    if (handler) handler(message.data);
  };
  socket.onclose = () => {
    text("link", "disconnected: reconnecting…");
    document.getElementById("link").className = "bad";
    setTimeout(connect, 1000);
  };
}

canvas.addEventListener("click", (event) => {
  if (!gcs.world) return;
  const bounds = canvas.getBoundingClientRect();
  const px = (event.clientX - bounds.left) * (canvas.width / bounds.width);
  const py = (event.clientY - bounds.top) * (canvas.height / bounds.height);
  const [x, y] = toWorld(px, py);
  const [width, height] = gcs.world.size_m;
  if (x < 0 || y < 0 || x > width || y > height) return;
  if (gcs.isDrawingNoGo) {
    drawNoGoCorner([x, y]);
    return;
  }
  gcs.goal = [x, y, 0.0];
  gcs.plan = null;
  text("goal", `goal ${x.toFixed(1)}, ${y.toFixed(1)} m: planning…`);
  text("plan-summary", "planning…");
  document.getElementById("send-mission").disabled = true;
  send({ request: "plan", goal_m: gcs.goal });
  requestDrawing();
});

// A no-go area takes two clicks on the map, at opposite corners.
function drawNoGoCorner(point) {
  if (!gcs.noGoCorner) {
    gcs.noGoCorner = point;
    text("no-go-summary", "click the opposite corner");
  } else {
    send({ request: "no_go", corner_m: gcs.noGoCorner, opposite_m: point });
    gcs.noGoCorner = null;
    gcs.isDrawingNoGo = false;
    document.getElementById("draw-no-go").classList.remove("active");
    text("no-go-summary", "re-planning…");
  }
  requestDrawing();
}

document.getElementById("draw-no-go").addEventListener("click", () => {
  gcs.isDrawingNoGo = !gcs.isDrawingNoGo;
  gcs.noGoCorner = null;
  document.getElementById("draw-no-go").classList.toggle("active", gcs.isDrawingNoGo);
  text("no-go-summary", gcs.isDrawingNoGo ? "click a corner of the no-go area" : `${gcs.noGoAreas.length} no-go area(s)`);
  requestDrawing();
});

document.getElementById("clear-no-go").addEventListener("click", () => send({ request: "clear_no_go" }));

document.getElementById("send-mission").addEventListener("click", () => {
  if (gcs.goal) send({ request: "mission", waypoints_m: [gcs.goal] });
});

for (const button of document.querySelectorAll("button.mode")) {
  button.addEventListener("click", () => {
    text("gate-answer", `${button.dataset.mode}: asking…`);
    document.getElementById("gate-answer").className = "";
    send({ request: "mode", mode: button.dataset.mode });
  });
}

setInterval(showServices, 1000);
setInterval(sendSticks, REMOTE_PERIOD_MS);
connect();
