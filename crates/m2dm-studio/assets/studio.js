// m2dm studio: the page's logic. It talks to the server's JSON API and draws the skeleton on a 2D canvas with a
// perspective camera of its own (no library). `window.studio` exposes the state for the browser tests.
"use strict";

const studio = {
  info: null, // GET /api/health's model
  motion: null, // the last motion the API returned
  frame: 0,
  playing: false,
  speed: 1,
  renders: 0, // frames drawn, for tests
  busy: false,
  lastError: null,
  camera: { azimuth: Math.PI / 4, elevation: 0.3, distance: 3.4 },
};
window.studio = studio;

const $ = (id) => document.getElementById(id);
const BACKGROUND = "#1e1e24";
const PALETTE = ["#f2c14e", "#f78154", "#4d9de0", "#5fad56", "#e15554", "#b78df0", "#3bceac"];

// ---- the API ----

// A server started with --token needs it on every API request: the page takes it from #token=... once and keeps
// it for the tab's session (it never goes into a URL the server logs, except the download links).
const TOKEN = (() => {
  const match = location.hash.match(/token=([^&]+)/);
  if (match) {
    sessionStorage.setItem("m2dm-token", decodeURIComponent(match[1]));
    history.replaceState(null, "", location.pathname);
  }
  return sessionStorage.getItem("m2dm-token");
})();

async function api(path, body) {
  const headers = body === undefined ? {} : { "Content-Type": "application/json" };
  if (TOKEN) headers.Authorization = `Bearer ${TOKEN}`;
  const response = await fetch(path, {
    method: body === undefined ? "GET" : "POST",
    headers,
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  const json = await response.json().catch(() => ({ error: `the server answered ${response.status}` }));
  if (!response.ok) {
    const error = new Error(json.error || `the server answered ${response.status}`);
    error.retryAfter = Number(response.headers.get("Retry-After")) || 0;
    error.status = response.status;
    throw error;
  }
  return json;
}

function setStatus(text, kind) {
  const status = $("status");
  status.textContent = text;
  status.className = kind || "";
}

function setBusy(busy) {
  studio.busy = busy;
  for (const id of ["generate", "compose", "add-segment"]) $(id).disabled = busy;
  $("edit").disabled = busy || !studio.motion;
  $("extend").disabled = busy || !studio.motion;
}

// Runs one request, retrying (at most three times) when the server says it is busy.
async function request(what, path, body) {
  setBusy(true);
  setStatus(`${what}…`, "busy");
  const started = performance.now();
  try {
    for (let attempt = 0; ; attempt++) {
      try {
        const motion = await api(path, body);
        const seconds = ((performance.now() - started) / 1000).toFixed(1);
        setStatus(`${motion.frames} frames (${(motion.frames / motion.fps).toFixed(1)} s) in ${seconds} s`);
        studio.lastError = null;
        show(motion);
        return motion;
      } catch (error) {
        if (error.status === 503 && attempt < 3) {
          setStatus(`The server is busy; trying again in ${error.retryAfter || 1} s…`, "busy");
          await new Promise((done) => setTimeout(done, 1000 * (error.retryAfter || 1)));
          continue;
        }
        throw error;
      }
    }
  } catch (error) {
    studio.lastError = error.message;
    setStatus(error.message, "error");
    return null;
  } finally {
    setBusy(false);
  }
}

function sampling() {
  const number = (id) => Number($(id).value);
  return { seed: number("seed"), steps: number("steps"), guidance: number("guidance") };
}

function framesOf(seconds) {
  const { fps, rate } = studio.info;
  return Math.max(rate, Math.round((seconds * fps) / rate) * rate);
}

// ---- the forms ----

function generate(event) {
  event.preventDefault();
  const body = { text: $("prompt").value, ...sampling() };
  if (!$("free-length").checked) body.length = Math.min(framesOf(Number($("length").value)), studio.info.max_frames);
  request("Generating", "/api/generate", body);
}

function addSegment(text, seconds) {
  const item = document.createElement("li");
  item.innerHTML =
    '<div class="row"><input type="text" class="segment-text" maxlength="1000">' +
    '<input type="number" class="segment-seconds" min="0.2" step="0.2"> s' +
    '<button type="button" class="remove" title="remove this prompt">×</button></div>';
  item.querySelector(".segment-text").value = text;
  item.querySelector(".segment-seconds").value = seconds;
  item.querySelector(".remove").addEventListener("click", () => item.remove());
  $("segments").appendChild(item);
}

function compose(event) {
  event.preventDefault();
  const segments = [...$("segments").children].map((item) => ({
    text: item.querySelector(".segment-text").value,
    length: `${item.querySelector(".segment-seconds").value}s`,
  }));
  request("Composing", "/api/compose", { segments, ...sampling() });
}

function edit(event) {
  event.preventDefault();
  if (!studio.motion) return;
  const span = [framesOf(Number($("span-start").value)), framesOf(Number($("span-end").value))];
  if (Number($("span-start").value) === 0) span[0] = 0;
  request("Regenerating the span", "/api/edit", {
    source: studio.motion.id,
    span,
    text: $("edit-prompt").value,
    ...sampling(),
  });
}

function extend(event) {
  event.preventDefault();
  if (!studio.motion) return;
  request("Continuing", "/api/extend", {
    source: studio.motion.id,
    length: framesOf(Number($("extend-to").value)),
    text: $("extend-prompt").value,
    ...sampling(),
  });
}

// ---- showing a motion ----

function show(motion) {
  studio.motion = motion;
  studio.frame = 0;
  studio.playing = true;
  studio.bounds = bounds(motion);
  $("play").disabled = false;
  $("play").textContent = "Pause";
  $("scrub").disabled = false;
  $("scrub").max = motion.frames - 1;
  $("edit").disabled = studio.busy;
  $("extend").disabled = studio.busy;
  const seconds = motion.frames / motion.fps;
  $("span-end").max = seconds;
  $("span-start").max = seconds;
  $("extend-to").min = (motion.frames + studio.info.rate) / motion.fps;
  if (Number($("extend-to").value) * motion.fps <= motion.frames) $("extend-to").value = (motion.frames / motion.fps + 2).toFixed(1);
  const downloads = $("downloads");
  downloads.innerHTML = "";
  const labels = { "motion.bvh": "BVH", "motion.glb": "GLB", "motion.gif": "GIF", "features.npy": "features.npy", "joints.npy": "joints.npy" };
  for (const [name, href] of Object.entries(motion.downloads)) {
    const item = document.createElement("li");
    const link = document.createElement("a");
    link.href = TOKEN ? `${href}?token=${encodeURIComponent(TOKEN)}` : href;
    link.download = `m2dm-${motion.id.slice(0, 8)}-${name}`;
    link.textContent = labels[name] || name;
    link.id = `download-${name.replace(".", "-")}`;
    item.appendChild(link);
    downloads.appendChild(item);
  }
  drawTimeline(motion);
}

function drawTimeline(motion) {
  const bar = $("timeline-bar");
  bar.innerHTML = "";
  const captions = motion.captions;
  captions.forEach(([start, text], i) => {
    const end = i + 1 < captions.length ? captions[i + 1][0] : motion.frames;
    const part = document.createElement("div");
    part.style.flex = String(Math.max(1, end - start));
    part.style.background = PALETTE[i % PALETTE.length];
    part.textContent = text;
    part.title = `${text} (${(start / motion.fps).toFixed(1)}–${(end / motion.fps).toFixed(1)} s)`;
    bar.appendChild(part);
  });
}

function captionAt(frame) {
  let caption = "";
  for (const [start, text] of studio.motion.captions) if (start <= frame) caption = text;
  return caption;
}

function bounds(motion) {
  let min = Infinity;
  let max = -Infinity;
  for (const pose of motion.joints) for (const [, y] of pose) { min = Math.min(min, y); max = Math.max(max, y); }
  return { floor: Math.min(0, min), height: max - Math.min(0, min) };
}

// ---- drawing ----

// Chains of the skeleton from its parents: a chain starts at the root and wherever a joint has several children.
function chainsOf(parents) {
  const children = parents.map(() => []);
  parents.forEach((p, j) => { if (p !== null) children[p].push(j); });
  const chain = parents.map(() => 0);
  let next = 0;
  const visit = (j, c) => {
    chain[j] = c;
    for (const k of children[j]) visit(k, children[j].length > 1 ? ++next : c);
  };
  parents.forEach((p, j) => { if (p === null) visit(j, next); });
  return chain;
}

function projector(canvas, target) {
  const { azimuth, elevation, distance } = studio.camera;
  const eye = [
    target[0] + distance * Math.cos(elevation) * Math.sin(azimuth),
    target[1] + distance * Math.sin(elevation),
    target[2] + distance * Math.cos(elevation) * Math.cos(azimuth),
  ];
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const norm = (a) => { const l = Math.hypot(...a); return [a[0] / l, a[1] / l, a[2] / l]; };
  const forward = norm(sub(target, eye));
  const right = norm(cross(forward, [0, 1, 0]));
  const up = cross(right, forward);
  const focal = canvas.height * 1.1;
  return (p) => {
    const v = sub(p, eye);
    const z = dot(v, forward);
    if (z < 0.1) return null;
    return [canvas.width / 2 + (focal * dot(v, right)) / z, canvas.height / 2 - (focal * dot(v, up)) / z];
  };
}

function line(ctx, project, a, b) {
  const p = project(a);
  const q = project(b);
  if (!p || !q) return;
  ctx.beginPath();
  ctx.moveTo(p[0], p[1]);
  ctx.lineTo(q[0], q[1]);
  ctx.stroke();
}

function draw() {
  const canvas = $("viewer");
  const ctx = canvas.getContext("2d");
  ctx.fillStyle = BACKGROUND;
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  const motion = studio.motion;
  if (!motion || !studio.info) return;
  const frame = Math.min(motion.frames - 1, Math.floor(studio.frame));
  const pose = motion.joints[frame];
  const floor = studio.bounds.floor;
  const root = pose[0];
  const project = projector(canvas, [root[0], floor + 0.9, root[2]]);

  // The floor: a grid of half-metre squares around the root.
  ctx.strokeStyle = "#3a3a44";
  ctx.lineWidth = 1;
  const cx = Math.round(root[0] * 2) / 2;
  const cz = Math.round(root[2] * 2) / 2;
  for (let i = -6; i <= 6; i++) {
    line(ctx, project, [cx + i * 0.5, floor, cz - 3], [cx + i * 0.5, floor, cz + 3]);
    line(ctx, project, [cx - 3, floor, cz + i * 0.5], [cx + 3, floor, cz + i * 0.5]);
  }
  // The root's path on the floor: all of it faint, the part walked so far bright.
  for (let t = 1; t < motion.frames; t++) {
    ctx.strokeStyle = t <= frame ? "#e8e8f0" : "#55555f";
    ctx.lineWidth = t <= frame ? 2 : 1;
    const a = motion.joints[t - 1][0];
    const b = motion.joints[t][0];
    line(ctx, project, [a[0], floor, a[2]], [b[0], floor, b[2]]);
  }
  // The skeleton.
  const parents = studio.info.parents;
  const chains = studio.chains || (studio.chains = chainsOf(parents));
  ctx.lineWidth = 4;
  ctx.lineCap = "round";
  parents.forEach((p, j) => {
    if (p === null) return;
    ctx.strokeStyle = PALETTE[chains[j] % PALETTE.length];
    line(ctx, project, pose[p], pose[j]);
  });
  ctx.fillStyle = "#ffffff";
  for (const joint of pose) {
    const p = project(joint);
    if (p) { ctx.beginPath(); ctx.arc(p[0], p[1], 3, 0, 2 * Math.PI); ctx.fill(); }
  }
  studio.renders++;
  $("caption").textContent = captionAt(frame);
  $("frame-label").textContent = `${frame + 1} / ${motion.frames}`;
  $("scrub").value = frame;
}

let lastTime = null;
function tick(time) {
  if (lastTime !== null && studio.playing && studio.motion) {
    studio.frame += ((time - lastTime) / 1000) * studio.motion.fps * studio.speed;
    if (studio.frame >= studio.motion.frames) studio.frame %= studio.motion.frames;
  }
  lastTime = time;
  draw();
  requestAnimationFrame(tick);
}

function togglePlay() {
  if (!studio.motion) return;
  studio.playing = !studio.playing;
  $("play").textContent = studio.playing ? "Pause" : "Play";
}

// ---- the camera ----

function bindCamera(canvas) {
  let drag = null;
  canvas.addEventListener("pointerdown", (e) => {
    drag = { x: e.clientX, y: e.clientY };
    canvas.setPointerCapture(e.pointerId);
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const c = studio.camera;
    c.azimuth -= (e.clientX - drag.x) * 0.01;
    c.elevation = Math.min(1.45, Math.max(-0.1, c.elevation + (e.clientY - drag.y) * 0.01));
    drag = { x: e.clientX, y: e.clientY };
  });
  canvas.addEventListener("pointerup", () => { drag = null; });
  canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    studio.camera.distance = Math.min(15, Math.max(1.5, studio.camera.distance * Math.exp(e.deltaY * 0.001)));
  }, { passive: false });
}

// ---- start ----

async function start() {
  $("generate-form").addEventListener("submit", generate);
  $("compose-form").addEventListener("submit", compose);
  $("edit-form").addEventListener("submit", edit);
  $("extend-form").addEventListener("submit", extend);
  $("add-segment").addEventListener("click", () => addSegment("a person jumps", 2));
  $("free-length").addEventListener("change", () => { $("length").disabled = $("free-length").checked; });
  $("random-seed").addEventListener("click", () => { $("seed").value = Math.floor(Math.random() * 1e9); });
  $("play").addEventListener("click", togglePlay);
  $("speed").addEventListener("change", () => { studio.speed = Number($("speed").value); });
  $("scrub").addEventListener("input", () => { studio.frame = Number($("scrub").value); });
  document.addEventListener("keydown", (e) => {
    if (e.code === "Space" && !["INPUT", "TEXTAREA", "SELECT", "BUTTON"].includes(document.activeElement.tagName)) {
      e.preventDefault();
      togglePlay();
    }
  });
  addSegment("a person walks forward", 3);
  addSegment("a person jumps", 2);
  bindCamera($("viewer"));
  requestAnimationFrame(tick);
  try {
    const health = await api("/api/health");
    studio.info = health.model;
    const m = health.model;
    $("model-info").textContent =
      `model ${m.name}: up to ${(m.max_frames / m.fps).toFixed(1)} s per prompt, ${m.diffusion_steps} diffusion steps`;
    $("steps").max = m.diffusion_steps;
    $("steps").value = m.default_steps;
    $("length").max = m.max_frames / m.fps;
    setBusy(false);
  } catch (error) {
    setStatus(`cannot reach the server: ${error.message}`, "error");
  }
}

setBusy(true);
document.addEventListener("DOMContentLoaded", start);
