// The FAVORITE viewer: plays a job's motion.glb (or a dropped motion) with three.js.
// window.favorViewer exposes what a person's browser shows, for the headless test:
//   ready (a promise of the load), duration, markers, seek(t), play(), pause(), playing(),
//   time(), project(name) / projectCenter(name) / projectPoint(x, y, z) (CSS pixels on the canvas),
//   viewProjection() (column-major projection x view of the camera),
//   firstFrameMs (page start to the first rendered frame of the motion), timings (ms since page
//   start: module = viewer.js running (three.js evaluated), renderer = the WebGL context made,
//   received = the GLB's bytes, parsed = GLTFLoader done).
// The page loads it bundled with three.js (scripts/setup_web.sh: esbuild -> vendor/viewer.bundle.js).
import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const started = performance.now();
const $ = (id) => document.getElementById(id);
const canvas = $("view");
const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
const rendererMs = performance.now();
renderer.setPixelRatio(1);
renderer.setSize(canvas.clientWidth, canvas.clientHeight, false);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0xdde3ea);
scene.add(new THREE.HemisphereLight(0xffffff, 0x8a8070, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(2, 4, 3);
scene.add(sun);
const grid = new THREE.GridHelper(10, 20, 0x8899aa, 0xb8c2cc);
scene.add(grid);
const camera = new THREE.PerspectiveCamera(40, canvas.clientWidth / canvas.clientHeight, 0.05, 100);
camera.position.set(3, 2, 3);
const controls = new OrbitControls(camera, canvas);
let quiet = false; // framing a new motion moves the camera: one render follows, not one per move
controls.addEventListener("change", () => { if (!quiet) render(); });

let mixer = null, action = null, clip = null, root = null, playing = false, last = null;
let markers = [], resolveReady, rejectReady;
const ready = new Promise((res, rej) => { resolveReady = res; rejectReady = rej; });
ready.catch(() => {});
const viewer = { ready, duration: 0, markers, firstFrameMs: null, timings: { module: started, renderer: rendererMs } };
window.favorViewer = viewer;

function render() { renderer.render(scene, camera); }

function status(text) { $("status").textContent = text; }

function setTime(t, draw = true) {
  if (!mixer) return;
  const clamped = Math.min(Math.max(t, 0), clip.duration);
  action.time = clamped;
  mixer.setTime(clamped);
  $("scrub").value = String(clamped);
  $("clock").textContent = `${clamped.toFixed(2)} / ${clip.duration.toFixed(2)} s`;
  if (draw) render();
}

function tick(now) {
  if (playing && mixer) {
    const dt = last === null ? 0 : (now - last) / 1000;
    let t = action.time + dt;
    if (t > clip.duration) t = 0;
    setTime(t);
  }
  last = now;
  requestAnimationFrame(tick);
}

function setPlaying(on) {
  playing = on && !!mixer;
  $("play").textContent = playing ? "Pause" : "Play";
}

function frame(object) {
  const box = new THREE.Box3();
  object.updateMatrixWorld(true);
  object.traverse((o) => {
    if (o.isBone || (o.isMesh && !o.isSkinnedMesh)) {
      if (o.isMesh) box.expandByObject(o);
      else box.expandByPoint(o.getWorldPosition(new THREE.Vector3()));
    }
  });
  if (box.isEmpty()) return;
  const centre = box.getCenter(new THREE.Vector3());
  const size = Math.max(box.getSize(new THREE.Vector3()).length(), 1.0);
  // in front of the body and a little to its right (most grasps are right-handed), from above
  let view = new THREE.Vector3(0.9, 0.55, 1.3);
  const left = object.getObjectByName("left_hip"), right = object.getObjectByName("right_hip");
  if (left && right) {
    const up = new THREE.Vector3(0, 1, 0);
    const lateral = left.getWorldPosition(new THREE.Vector3()).sub(right.getWorldPosition(new THREE.Vector3()));
    lateral.y = 0;
    if (lateral.lengthSq() > 1e-8) {
      lateral.normalize();
      const forward = new THREE.Vector3().crossVectors(lateral, up);
      view = forward.multiplyScalar(1.2).addScaledVector(lateral, -0.7).addScaledVector(up, 0.6);
    }
  }
  camera.position.copy(centre).add(view.normalize().multiplyScalar(size * 1.5));
  camera.near = size / 100;
  camera.far = size * 20;
  camera.updateProjectionMatrix();
  controls.target.copy(centre);
  quiet = true;
  controls.update();
  quiet = false;
  grid.position.y = box.min.y;
}

function showInfo(gltf) {
  const favor = (gltf.parser.json.scenes?.[0]?.extras?.favor) || {};
  $("instruction").textContent = favor.instruction || "—";
  $("program").textContent = favor.program || "—";
  const body = $("metrics").querySelector("tbody");
  body.replaceChildren();
  for (const [k, v] of Object.entries(favor.metrics || {})) {
    const tr = document.createElement("tr");
    const value = typeof v === "number" ? (Number.isInteger(v) ? String(v) : v.toFixed(3)) : String(v);
    tr.append(Object.assign(document.createElement("td"), { textContent: k }),
              Object.assign(document.createElement("td"), { textContent: value }));
    body.append(tr);
  }
  const events = $("events");
  events.replaceChildren();
  const track = $("markers");
  track.replaceChildren();
  for (const m of markers) {
    events.append(Object.assign(document.createElement("li"),
      { textContent: `${m.time.toFixed(2)} s — ${m.type} ${m.object} (${m.hand} hand)` }));
    const tick = Object.assign(document.createElement("div"), { className: `marker ${m.type}`, title: m.name });
    tick.style.left = `${(100 * m.time) / Math.max(clip.duration, 1e-6)}%`;
    tick.addEventListener("click", () => { setPlaying(false); setTime(m.time); });
    track.append(tick);
  }
}

function load(buffer, label) {
  const loader = new GLTFLoader();
  viewer.timings.received = performance.now();
  loader.parse(buffer, "", (gltf) => {
    viewer.timings.parsed = performance.now();
    if (root) scene.remove(root);
    root = gltf.scene;
    root.traverse((o) => { if (o.isSkinnedMesh) o.frustumCulled = false; });
    scene.add(root);
    clip = gltf.animations[0];
    if (!clip) { status(`${label}: no animation`); rejectReady(new Error("no animation")); return; }
    mixer = new THREE.AnimationMixer(root);
    action = mixer.clipAction(clip);
    action.play();
    markers.splice(0, markers.length, ...((gltf.parser.json.animations?.[0]?.extras?.markers) || []));
    viewer.duration = clip.duration;
    $("scrub").max = String(clip.duration);
    $("scrub").disabled = false;
    $("play").disabled = false;
    showInfo(gltf);
    setTime(0, false);
    frame(root);
    render(); // the first frame of the motion: its shaders are compiled here
    viewer.firstFrameMs = performance.now();
    status(`${label}: ${clip.duration.toFixed(2)} s, ${markers.length} events`);
    setPlaying(!new URLSearchParams(location.search).has("paused"));
    resolveReady(viewer);
  }, (err) => { status(`${label}: ${err.message || err}`); rejectReady(err); });
}

function headers() {
  const key = $("key").value || sessionStorage.getItem("favor-api-key") || "";
  if ($("key").value) sessionStorage.setItem("favor-api-key", key);
  return key ? { "X-API-Key": key } : {};
}

async function fetchGlb(url, label, init = {}) {
  status(`loading ${label} …`);
  // the API key goes only to this gateway
  const own = new URL(url, location.href).origin === location.origin;
  const { early: wanted, ...options } = init;
  const early = window.favorEarly;
  window.favorEarly = null;
  let resp, body = null;
  try {
    if (early && wanted === early.job) ({ resp, body } = await early.answer);
    else resp = await fetch(url, { ...options, headers: { ...(own ? headers() : {}), ...(options.headers || {}) } });
    if (resp.ok && body === null) body = await resp.arrayBuffer();
  } catch (err) {
    status(`${label}: ${err.message || err}`);
    rejectReady(err);
    return;
  }
  if (!resp.ok) {
    let detail = resp.statusText;
    try { detail = (await resp.json()).detail || detail; } catch { /* not a problem document */ }
    status(`${label}: ${resp.status} ${detail}`);
    rejectReady(new Error(detail));
    return;
  }
  load(body, label);
}

// the page's own helpers for tests and scripts ---------------------------------------------
function toScreen(v) {
  const p = v.clone().project(camera);
  return { x: (p.x + 1) / 2 * canvas.clientWidth, y: (1 - p.y) / 2 * canvas.clientHeight, depth: p.z };
}
viewer.seek = (t) => { setPlaying(false); setTime(t); };
viewer.play = () => setPlaying(true);
viewer.pause = () => setPlaying(false);
viewer.playing = () => playing;
viewer.time = () => (action ? action.time : 0);
viewer.project = (name) => {
  const o = root && root.getObjectByName(name);
  if (!o) return null;
  root.updateMatrixWorld(true);
  return toScreen(o.getWorldPosition(new THREE.Vector3()));
};
viewer.projectCenter = (name) => {
  const o = root && root.getObjectByName(name);
  if (!o) return null;
  root.updateMatrixWorld(true);
  const box = new THREE.Box3().setFromObject(o);
  return box.isEmpty() ? null : toScreen(box.getCenter(new THREE.Vector3()));
};
viewer.projectPoint = (x, y, z) => toScreen(new THREE.Vector3(x, y, z));
viewer.viewProjection = () => {
  camera.updateMatrixWorld(true);
  return new THREE.Matrix4().multiplyMatrices(camera.projectionMatrix, camera.matrixWorldInverse).toArray();
};

// wiring ---------------------------------------------------------------------------------------
$("play").addEventListener("click", () => setPlaying(!playing));
$("key-form").addEventListener("submit", (e) => e.preventDefault());
$("scrub").addEventListener("input", (e) => { setPlaying(false); setTime(Number(e.target.value)); });
const stage = $("stage");
stage.addEventListener("dragover", (e) => { e.preventDefault(); stage.classList.add("dragging"); });
stage.addEventListener("dragleave", () => stage.classList.remove("dragging"));
stage.addEventListener("drop", async (e) => {
  e.preventDefault();
  stage.classList.remove("dragging");
  const file = e.dataTransfer.files[0];
  if (!file) return;
  const bytes = await file.arrayBuffer();
  if (file.name.toLowerCase().endsWith(".json")) {
    await fetchGlb("/exports/glb", file.name, { method: "POST", body: bytes, headers: { "Content-Type": "application/json" } });
  } else {
    load(bytes, file.name);
  }
});

requestAnimationFrame(tick);
const params = new URLSearchParams(location.search);
const job = params.get("job");
const src = params.get("src");
if (!job && !src) render(); // the empty stage; a motion on its way draws its own first frame
if (job) {
  if (!/^[0-9a-f]{32}$/.test(job)) { status(`not a job id: ${job}`); rejectReady(new Error("bad job id")); }
  else fetchGlb(`/jobs/${job}/motion.glb?scene=true`, `job ${job}`, { early: job });
} else if (src) {
  fetchGlb(new URL(src, location.href).href, src);
}
