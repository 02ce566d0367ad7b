// resdock replay viewer. three.js comes inline (#three-src) and is imported from a blob: URL,
// the recording from #resdock-data; nothing is fetched from the network.
const statusEl = document.getElementById("status");
function fail(msg) {
  statusEl.textContent = "error: " + msg;
  statusEl.className = "error";
  document.body.dataset.state = "error";
  throw new Error(msg);
}
const data = JSON.parse(document.getElementById("resdock-data").textContent);
// Live mode (`resdock teleop`): the episode arrives over a WebSocket of the page's own host;
// the first `start` message gives its reset frame, `frame` messages append to it.
let ws = null;
if (data.live) {
  statusEl.textContent = "waiting for an attempt: press the SpaceMouse's left button";
  ws = new WebSocket(`ws://${location.host}${data.live}`);
  const first = await new Promise((resolve) => {
    ws.onmessage = (m) => { const msg = JSON.parse(m.data); if (msg.type === "start") resolve(msg); };
    ws.onclose = () => fail("the live view's server closed the connection");
  });
  data.episodes = [first.episode];
}
if (!data || !Array.isArray(data.episodes) || data.episodes.length === 0) fail("no episode in the recording");
for (const e of data.episodes) if (!e.frames || e.frames.length === 0) fail(`episode ${e.label} has no frames`);
const threeUrl = URL.createObjectURL(new Blob([document.getElementById("three-src").textContent], { type: "text/javascript" }));
const THREE = await import(threeUrl);

const eps = data.episodes;
let nFrames = Math.max(...eps.map((e) => e.frames.length));
const view = document.getElementById("view");
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
view.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xdfe4ea);
const camera = new THREE.PerspectiveCamera(40, 1, 0.005, 50);
camera.up.set(0, 0, 1);
scene.add(new THREE.HemisphereLight(0xffffff, 0x606060, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(3, -4, 6);
scene.add(sun);
// The floor (world z = 0, the robot's base_link) with a 0.5 m grid.
const floor = new THREE.GridHelper(6, 12, 0x8899aa, 0xaab4c0);
floor.rotation.x = Math.PI / 2;
scene.add(floor);

const setPose = (o, p) => { o.position.set(p[0], p[1], p[2]); o.quaternion.set(p[3], p[4], p[5], p[6]); };
function material(color, ghost) {
  return new THREE.MeshStandardMaterial({ color, roughness: 0.6, metalness: 0.1,
    transparent: ghost, opacity: ghost ? 0.35 : 1.0, depthWrite: !ghost });
}
function primitive(p, mat) {
  let g;
  const [a, b, c] = p.size;
  if (p.kind === "box") g = new THREE.BoxGeometry(2 * a, 2 * b, 2 * c);
  else if (p.kind === "cylinder") g = new THREE.CylinderGeometry(a, a, b, 40).rotateX(Math.PI / 2);
  else if (p.kind === "capsule") g = new THREE.CapsuleGeometry(a, b, 8, 24).rotateX(Math.PI / 2);
  else if (p.kind === "sphere") g = new THREE.SphereGeometry(a, 32, 16);
  else fail("unknown primitive " + p.kind);
  const m = new THREE.Mesh(g, mat);
  setPose(m, p.origin);
  return m;
}
function meshOf(v, mat) {
  const g = new THREE.BufferGeometry();
  g.setAttribute("position", new THREE.BufferAttribute(new Float32Array(v.vertices.flat()), 3));
  g.setIndex(v.triangles.flat());
  g.computeVertexNormals();
  return new THREE.Mesh(g, mat);
}
// KUKA orange robot, grey segment, dark pins, blue-grey base (the ghost: the same, translucent).
const COLORS = { robot: 0xff6a00, base_link: 0x505050, segment_body: 0xb8bcc4, pin: 0x303540, pad: 0x707070, bore: 0x4a6a8a, base_pad: 0x5a7a9a };
function buildRig(ghost) {
  const links = data.scene.links.map((l, i) => {
    const g = new THREE.Group();
    const mat = material(i === 0 ? COLORS.base_link : COLORS.robot, ghost);
    for (const p of l.parts) g.add(primitive(p, mat));
    scene.add(g);
    return g;
  });
  const segment = new THREE.Group(), base = new THREE.Group();
  for (const v of data.scene.meshes) {
    const key = v.name.startsWith("pin") ? "pin" : v.name.startsWith("segment_pad") ? "pad"
      : v.name.startsWith("bore") ? "bore" : v.name.startsWith("base_pad") ? "base_pad" : "segment_body";
    // The barrel and the bores' walls are translucent so the pins inside them stay visible.
    const see = key === "segment_body" || key === "bore";
    const mat = material(COLORS[key], ghost || see);
    if (see && !ghost) mat.opacity = key === "bore" ? 0.4 : 0.55;
    (v.body === "segment" ? segment : base).add(meshOf(v, mat));
  }
  scene.add(segment); scene.add(base);
  return { links, segment, base };
}
const rigs = eps.map((_, i) => buildRig(i > 0));
// A millimetre grid in the vertical plane through each bore's axis (x_B–z_B), 60 × 60 mm.
const bores = [-1, 1].map((sx) => {
  const g = new THREE.Group();
  // three's GridHelper lies in its x–z plane: here the x–z plane of B, through the bore axis.
  const fine = new THREE.GridHelper(0.06, 60, 0x4a6a8a, 0x9fb3c8);
  fine.position.set(sx * data.scene.pin_offset_m, 0, 0);
  const coarse = new THREE.GridHelper(0.06, 6, 0x203040, 0x203040);
  coarse.position.copy(fine.position);
  g.add(fine); g.add(coarse);
  scene.add(g);
  return g;
});

// Camera: orbit about a target (drag), zoom (wheel); presets.
const orbit = { target: new THREE.Vector3(1.3, 0, 1.0), dist: 5.0, az: -0.9, el: 0.35 };
function placeCamera() {
  const { target, dist, az, el } = orbit;
  camera.position.set(target.x + dist * Math.cos(el) * Math.cos(az), target.y + dist * Math.cos(el) * Math.sin(az), target.z + dist * Math.sin(el));
  camera.lookAt(target);
}
function preset(name) {
  const f = eps[0].frames[Math.min(frame, eps[0].frames.length - 1)];
  const b = new THREE.Object3D(); setPose(b, f.base);
  if (name === "cell") Object.assign(orbit, { target: new THREE.Vector3(1.2, 0, 1.0), dist: 5.2, az: -1.0, el: 0.3 });
  else {
    const sx = name === "pin0" ? -1 : 1;
    b.updateMatrix();
    const mouth = new THREE.Vector3(sx * data.scene.pin_offset_m, 0, 0).applyMatrix4(b.matrix);
    // Look along −y_B at the bore's x–z plane, where the mm grid is.
    const yB = new THREE.Vector3(0, 1, 0).applyQuaternion(b.quaternion);
    Object.assign(orbit, { target: mouth, dist: 0.14, az: Math.atan2(-yB.y, -yB.x), el: 0.12 });
  }
  placeCamera(); render();
}
let drag = null;
renderer.domElement.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; });
window.addEventListener("pointerup", () => { drag = null; });
window.addEventListener("pointermove", (e) => {
  if (!drag) return;
  orbit.az -= (e.clientX - drag[0]) * 0.005;
  orbit.el = Math.max(-1.5, Math.min(1.5, orbit.el + (e.clientY - drag[1]) * 0.005));
  drag = [e.clientX, e.clientY]; placeCamera(); render();
});
renderer.domElement.addEventListener("wheel", (e) => { e.preventDefault(); orbit.dist *= Math.exp(e.deltaY * 0.001); placeCamera(); render(); }, { passive: false });

// Controls.
const controls = document.getElementById("controls");
const el = (tag, attrs = {}, text = "") => { const x = document.createElement(tag); Object.assign(x, attrs); if (text) x.textContent = text; controls.appendChild(x); return x; };
const playBtn = el("button", { id: "play" }, "▶ play");
const back = el("button", { title: "step back (←)" }, "◀");
const fwd = el("button", { title: "step forward (→)" }, "▶|");
const speed = el("select", { id: "speed" });
for (const s of [0.1, 0.25, 0.5, 1, 2, 4]) speed.add(new Option(s + "×", s, s === 1, s === 1));
const scrub = el("input", { type: "range", min: 0, max: nFrames - 1, step: 1, value: 0, id: "scrub" });
const label = el("span", { id: "frame-label" });
el("span", { className: "sep" });
for (const [k, t] of [["cell", "whole cell"], ["pin0", "pin 0 (−x) mm grid"], ["pin1", "pin 1 (+x) mm grid"]]) el("button", { onclick: () => preset(k) }, t);
const legend = el("span", { id: "legend" });
legend.textContent = eps.map((e, i) => `${i ? "ghost" : "solid"}: ${e.label} — ${e.success ? "success" : "failed" + (e.failure ? " (" + e.failure + ")" : "")}`).join(" · ");

// Panels: time series with the current frame marked.
const SERIES = [
  ["lateral pin error (mm)", (f) => [f.lateral_mm]],
  ["insertion depth of the shallower pin (mm)", (f) => [f.depth_mm]],
  ["tilt to the goal (°)", (f) => [f.tilt_deg]],
  ["contact force on the segment (N)", (f) => [f.force_n]],
  ["wrist force (N) · torque (N·m)", (f) => [f.wrist_force_n ?? 0, f.wrist_torque_nm ?? 0]],
  ["|α·u| per axis (x y z rx ry rz)", (f) => f.residual.map(Math.abs)],
  ["hold counter (bar: success predicate holds)", (f) => [f.hold]],
];
const AXIS_COLORS = ["#d62728", "#2ca02c", "#1f77b4", "#9467bd", "#8c564b", "#e377c2"];
const panels = document.getElementById("panels");
const charts = SERIES.map(([title, get]) => {
  const box = document.createElement("div");
  const t = document.createElement("div"); t.className = "title"; box.appendChild(t);
  const c = document.createElement("canvas"); box.appendChild(c); panels.appendChild(box);
  return range({ title, get, t, c, lo: 0, hi: 0 });
});
function range(ch) {
  let lo = Infinity, hi = -Infinity;
  for (const e of eps) for (const f of e.frames) for (const v of ch.get(f)) { if (Number.isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); } }
  if (!(hi > lo)) { lo = (Number.isFinite(lo) ? lo : 0) - 1; hi = (Number.isFinite(hi) ? hi : 0) + 1; }
  ch.lo = lo; ch.hi = hi;
  return ch;
}
function drawChart(ch) {
  const c = ch.c, w = (c.width = c.clientWidth * (window.devicePixelRatio || 1)), h = (c.height = c.clientHeight * (window.devicePixelRatio || 1));
  const g = c.getContext("2d");
  g.clearRect(0, 0, w, h);
  const x = (k) => 4 + (k / Math.max(1, nFrames - 1)) * (w - 8);
  const y = (v) => h - 4 - ((v - ch.lo) / (ch.hi - ch.lo)) * (h - 8);
  eps.forEach((e, i) => {
    if (ch.title.startsWith("hold")) {
      g.fillStyle = i ? "rgba(44,160,44,0.15)" : "rgba(44,160,44,0.35)";
      e.frames.forEach((f, k) => { if (f.predicate) g.fillRect(x(k) - 1, h - 10 - 6 * i, Math.max(2, x(1) - x(0)), 5); });
    }
    const m = ch.get(e.frames[0]).length;
    for (let a = 0; a < m; a++) {
      g.strokeStyle = m > 1 ? AXIS_COLORS[a] : i ? "#888" : "#222";
      g.setLineDash(i ? [4, 3] : []);
      g.lineWidth = 1.5;
      g.beginPath();
      e.frames.forEach((f, k) => { const v = ch.get(f)[a]; k ? g.lineTo(x(k), y(v)) : g.moveTo(x(k), y(v)); });
      g.stroke();
    }
  });
  g.setLineDash([]);
  g.strokeStyle = "#e00"; g.lineWidth = 1;
  g.beginPath(); g.moveTo(x(frame), 0); g.lineTo(x(frame), h); g.stroke();
  const vals = eps.map((e) => ch.get(e.frames[Math.min(frame, e.frames.length - 1)]).map((v) => v.toFixed(2)).join(" ")).join(" | ");
  ch.t.textContent = `${ch.title}: ${vals}`;
}

let frame = 0, playing = false, acc = 0, last = null;
function show(k) {
  frame = Math.max(0, Math.min(nFrames - 1, k | 0));
  eps.forEach((e, i) => {
    const f = e.frames[Math.min(frame, e.frames.length - 1)];
    rigs[i].links.forEach((g, j) => setPose(g, f.links[j]));
    setPose(rigs[i].segment, f.segment);
    setPose(rigs[i].base, f.base);
    if (i === 0) for (const b of bores) setPose(b, f.base);
  });
  scrub.value = frame;
  const f0 = eps[0].frames[Math.min(frame, eps[0].frames.length - 1)];
  const end = frame >= eps[0].frames.length - 1 ? (eps[0].success ? " · success" : " · failed" + (eps[0].failure ? ": " + eps[0].failure + (eps[0].failure_phase ? " (" + eps[0].failure_phase + ")" : "") : "")) : "";
  label.textContent = `frame ${frame} / ${nFrames - 1} · t = ${f0.time_s.toFixed(2)} s · predicate ${f0.predicate ? "✔" : "✘"} · hold ${f0.hold}/${eps[0].tolerances[2]}${end}`;
  charts.forEach(drawChart);
  render();
}
function render() { renderer.render(scene, camera); }
function resize() {
  const w = view.clientWidth, h = view.clientHeight;
  renderer.setSize(w, h);
  camera.aspect = w / h; camera.updateProjectionMatrix();
  show(frame);
}
function tick(t) {
  if (playing) {
    if (last !== null) acc += ((t - last) / 1000) * data.control_hz * Number(speed.value);
    last = t;
    if (acc >= 1) { const n = Math.floor(acc); acc -= n; show(frame + n); if (frame >= nFrames - 1) setPlaying(false); }
    requestAnimationFrame(tick);
  }
}
function setPlaying(p) {
  playing = p; last = null; acc = 0;
  playBtn.textContent = p ? "❚❚ pause" : "▶ play";
  if (p) { if (frame >= nFrames - 1) show(0); requestAnimationFrame(tick); }
}
playBtn.onclick = () => setPlaying(!playing);
back.onclick = () => { setPlaying(false); show(frame - 1); };
fwd.onclick = () => { setPlaying(false); show(frame + 1); };
scrub.oninput = () => { setPlaying(false); show(Number(scrub.value)); };
window.addEventListener("keydown", (e) => {
  if (e.key === " ") { e.preventDefault(); setPlaying(!playing); }
  else if (e.key === "ArrowLeft") { setPlaying(false); show(frame - 1); }
  else if (e.key === "ArrowRight") { setPlaying(false); show(frame + 1); }
});
window.addEventListener("resize", resize);

// ?frame=N jumps to frame N (paused); ?camera=cell|pin0|pin1 picks a preset; ?play=1 plays.
const q = new URLSearchParams(location.search);
const qf = q.get("frame");
frame = qf !== null && Number.isFinite(Number(qf)) ? Math.max(0, Math.min(nFrames - 1, Number(qf) | 0)) : 0;
placeCamera();
resize();
preset(q.get("camera") || "cell");
statusEl.textContent = `${eps.length} episode(s), ${nFrames} frames at ${data.control_hz} Hz · drag to orbit, wheel to zoom, space / ← / →`;
// ?bench=N: draws N successive frames (poses, panels, WebGL) synchronously and records the mean
// milliseconds per frame in <body data-bench-ms> (gl.finish() included), for measuring.
const qb = Number(q.get("bench"));
if (qb > 0) {
  const gl = renderer.getContext(), t0 = performance.now();
  for (let i = 0; i < qb; i++) show(i % nFrames);
  gl.finish();
  document.body.dataset.benchMs = ((performance.now() - t0) / qb).toFixed(2);
  show(frame);
}
document.body.dataset.state = "ready";
if (q.get("play") === "1") setPlaying(true);

// Live: each frame is shown as it arrives. ?report=N: after N frames of an attempt, the page
// counts robot-orange pixels in its view on the attempt's first and latest frame and how many
// pixels differ between the two, and sends that back (the browser test reads it).
function robotPixels() {
  render();
  const c = renderer.domElement, g = document.createElement("canvas");
  g.width = c.width; g.height = c.height;
  const x = g.getContext("2d"); x.drawImage(c, 0, 0);
  return x.getImageData(0, 0, g.width, g.height).data;
}
function orange(px) {
  let n = 0;
  for (let i = 0; i < px.length; i += 4) { const [r, gg, b] = [px[i], px[i + 1], px[i + 2]]; if (r > 120 && r - gg > 60 && gg - b > 10 && b < 90) n++; }
  return n;
}
if (ws) {
  const want = Number(q.get("report")) || 0;
  let reported = false;
  const grow = () => {
    nFrames = Math.max(...eps.map((e) => e.frames.length));
    scrub.max = nFrames - 1;
    charts.forEach(range);
  };
  ws.onmessage = (m) => {
    const msg = JSON.parse(m.data);
    if (msg.type === "start") { eps[0] = msg.episode; reported = false; grow(); show(0); legend.textContent = "live: " + eps[0].label; }
    else if (msg.type === "frame") { eps[0].frames.push(msg.frame); grow(); show(nFrames - 1); }
    else if (msg.type === "kept") { eps[0].success = true; statusEl.textContent = `attempt ${msg.attempt}: docked in ${msg.steps} steps, kept (${msg.demos_in_file} in the file)`; show(frame); }
    else if (msg.type === "failed") { eps[0].failure = msg.failure; statusEl.textContent = `attempt ${msg.attempt}: not docked` + (msg.failure ? ` (${msg.failure})` : ""); show(frame); }
    else if (msg.type === "assisted") { eps[0].success = msg.success; statusEl.textContent = `attempt ${msg.attempt}: the policy ${msg.success ? "docked" : "did not dock"}, ${msg.corrected_steps} steps corrected`; show(frame); }
    else if (msg.type === "discarded") statusEl.textContent = `attempt ${msg.attempt}: discarded`;
    document.body.dataset.frames = String(eps[0].frames.length);
    if (want > 0 && !reported && eps[0].frames.length >= want) {
      reported = true;
      const k = frame;
      show(0); const a = robotPixels();
      show(k); const b = robotPixels();
      let d = 0;
      for (let i = 0; i < a.length; i += 4) if (Math.abs(a[i] - b[i]) > 24 || Math.abs(a[i + 1] - b[i + 1]) > 24 || Math.abs(a[i + 2] - b[i + 2]) > 24) d++;
      ws.send(JSON.stringify({ type: "viewer_report", frames: eps[0].frames.length, robot_pixels_first: orange(a), robot_pixels_last: orange(b), differing: d }));
    }
  };
  ws.onclose = () => { statusEl.textContent = "the teleop session ended"; };
  statusEl.textContent = "live · left button: new attempt · right button: discard";
}
