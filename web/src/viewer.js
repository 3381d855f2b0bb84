// The preview page's viewer: plays the clip's glTF (mesh, morph targets, weight and head
// animation) in sync with its audio. Everything it needs is inlined in the page by
// animepipe.preview.write_preview: the glb as base64 in <script id="animepipe-glb">, the audio
// as a data: URL on <audio id="animepipe-audio">; nothing is fetched.
//
// The audio is the clock: while it plays, the animation is set to audio.currentTime each frame.
// window.animepipePreview is the page's handle (the tests drive it from a headless browser):
//   ready          Promise of {names, duration, fps, frames, audioDuration, triangles}
//   play(), pause(), seek(t)
//   time()         the animation time shown, s
//   weightsAt(t)   {target name: morph weight} at time t (the shown time is kept)
//   weights()      the same at the shown time
//   framesDrawn()  frames rendered so far
//   clock()        "audio" (the animation follows audio.currentTime) or "wall" (no playable audio)
//   errors         messages of errors caught on the page

import {
  AnimationMixer,
  Box3,
  Color,
  DirectionalLight,
  HemisphereLight,
  LoopOnce,
  PerspectiveCamera,
  Scene,
  Vector3,
  WebGLRenderer,
} from "three";
import { OrbitControls } from "three/examples/jsm/controls/OrbitControls.js";
import { GLTFLoader } from "three/examples/jsm/loaders/GLTFLoader.js";

const errors = [];

function byId(id) {
  return document.getElementById(id);
}

function showError(message) {
  if (errors.includes(String(message))) return;
  errors.push(String(message));
  const box = byId("animepipe-error");
  if (box) {
    box.textContent = errors.join("\n");
    box.hidden = false;
  }
}

window.addEventListener("error", (e) => showError(e.message));
window.addEventListener("unhandledrejection", (e) => showError(e.reason && e.reason.message ? e.reason.message : e.reason));

function base64Bytes(text) {
  const bin = atob(text.replace(/\s+/g, ""));
  const out = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) out[i] = bin.charCodeAt(i);
  return out;
}

function parseGlb(bytes) {
  return new Promise((resolve, reject) => {
    new GLTFLoader().parse(bytes.buffer, "", resolve, (err) => reject(err instanceof Error ? err : new Error(String(err))));
  });
}

function formatTime(t) {
  const m = Math.floor(t / 60);
  const s = t - 60 * m;
  return `${m}:${s.toFixed(2).padStart(5, "0")}`;
}

function frameCamera(camera, controls, object) {
  const box = new Box3().setFromObject(object);
  const size = box.getSize(new Vector3());
  const center = box.getCenter(new Vector3());
  const radius = Math.max(size.x, size.y, size.z) || 1;
  const dist = (0.5 * radius) / Math.tan((camera.fov * Math.PI) / 360);
  camera.near = radius / 100;
  camera.far = radius * 100;
  camera.position.set(center.x + 0.15 * dist, center.y + 0.05 * dist, center.z + dist);
  camera.updateProjectionMatrix();
  controls.target.copy(center);
  controls.update();
}

async function start() {
  const canvas = byId("animepipe-view");
  const audio = byId("animepipe-audio");
  const button = byId("animepipe-play");
  const slider = byId("animepipe-seek");
  const label = byId("animepipe-time");

  const gltf = await parseGlb(base64Bytes(byId("animepipe-glb").textContent));
  const scene = new Scene();
  scene.background = new Color(0x3a3d42);
  scene.add(gltf.scene);
  scene.add(new HemisphereLight(0xfff4ea, 0x30343a, 1.6));
  const key = new DirectionalLight(0xffffff, 2.2);
  key.position.set(1, 1.2, 2);
  const rim = new DirectionalLight(0xbcd4ff, 0.9);
  rim.position.set(-1.5, 0.5, -1);
  scene.add(key, rim);

  let mesh = null;
  gltf.scene.traverse((o) => {
    if (!mesh && o.isMesh && o.morphTargetInfluences) mesh = o;
  });
  if (!mesh) throw new Error("the glTF has no mesh with morph targets");
  const names = Object.keys(mesh.morphTargetDictionary || {});
  const clip = gltf.animations[0];
  if (!clip) throw new Error("the glTF has no animation");
  const info = (gltf.parser.json.animations[0] || {}).extras || {};

  const renderer = new WebGLRenderer({ canvas, antialias: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  const camera = new PerspectiveCamera(30, 1, 0.01, 100);
  const controls = new OrbitControls(camera, canvas);
  controls.enableDamping = false;

  const mixer = new AnimationMixer(gltf.scene);
  const action = mixer.clipAction(clip);
  action.setLoop(LoopOnce, 1);
  action.clampWhenFinished = true;
  action.play();

  const evaluate = (t) => {
    action.enabled = true;
    action.paused = false;
    action.time = Math.min(Math.max(t, 0), clip.duration);
    mixer.update(0);
  };
  evaluate(0);
  frameCamera(camera, controls, gltf.scene);

  const resize = () => {
    const w = canvas.clientWidth || window.innerWidth;
    const h = canvas.clientHeight || window.innerHeight;
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
  };
  window.addEventListener("resize", resize);
  resize();

  // the clock: the audio while it can play; a wall clock where it cannot (no audio output)
  const audioOk = () => audio && !audio.error && Number.isFinite(audio.duration);
  const duration = Math.max(clip.duration, audioOk() ? audio.duration : 0);
  let shown = 0;
  let playing = false;
  let wallStart = 0;
  let wallFrom = 0;
  let useWall = false;

  const now = () => {
    if (!playing) return shown;
    if (!useWall) return audio.currentTime;
    return wallFrom + (performance.now() - wallStart) / 1000;
  };
  const play = async () => {
    if (shown >= duration - 1e-3) shown = 0;
    playing = true;
    useWall = !audioOk();
    if (!useWall) {
      audio.currentTime = shown;
      try {
        await audio.play();
      } catch (err) {
        if (err && err.name === "NotAllowedError") {
          playing = false; // the browser wants a click first
          button.textContent = "Play";
          return;
        }
        useWall = true;
      }
    }
    wallFrom = shown;
    wallStart = performance.now();
    button.textContent = "Pause";
  };
  const pause = () => {
    shown = now();
    playing = false;
    if (audio) audio.pause();
    button.textContent = "Play";
  };
  const seek = (t) => {
    shown = Math.min(Math.max(Number(t), 0), duration);
    if (audioOk()) audio.currentTime = shown;
    wallFrom = shown;
    wallStart = performance.now();
  };
  button.addEventListener("click", () => (playing ? pause() : play()));
  slider.max = String(duration);
  slider.step = String(1 / (info.fps || 60));
  slider.addEventListener("input", () => seek(slider.value));
  if (audio) audio.addEventListener("ended", () => { if (!useWall) { shown = duration; pause(); } });
  window.addEventListener("keydown", (e) => {
    if (e.code === "Space") {
      e.preventDefault();
      playing ? pause() : play();
    }
  });

  let drawn = 0;
  const draw = () => {
    requestAnimationFrame(draw);
    let t = now();
    if (playing && t >= duration) {
      shown = duration;
      pause();
      t = duration;
    }
    if (playing) shown = t;
    evaluate(t);
    renderer.render(scene, camera);
    drawn += 1;
    slider.value = String(t);
    label.textContent = `${formatTime(t)} / ${formatTime(duration)}`;
  };
  requestAnimationFrame(draw);

  const current = () => {
    const out = {};
    for (const n of names) out[n] = mesh.morphTargetInfluences[mesh.morphTargetDictionary[n]];
    return out;
  };
  const handle = window.animepipePreview;
  Object.assign(handle, {
    play,
    pause,
    seek,
    time: () => now(),
    weights: current,
    weightsAt: (t) => {
      evaluate(Number(t));
      const out = current();
      evaluate(now());
      return out;
    },
    framesDrawn: () => drawn,
    clock: () => (useWall ? "wall" : "audio"),
  });
  return {
    names,
    duration: clip.duration,
    fps: info.fps || null,
    frames: clip.tracks.length ? clip.tracks[0].times.length : 0,
    audioDuration: audioOk() ? audio.duration : null,
    triangles: renderer.info.render.triangles,
    webgl: renderer.capabilities.isWebGL2 ? 2 : 1,
  };
}

function audioReady() {
  const audio = byId("animepipe-audio");
  if (!audio || audio.readyState >= 1 || audio.error) return Promise.resolve();
  return new Promise((resolve) => {
    audio.addEventListener("loadedmetadata", resolve, { once: true });
    audio.addEventListener("error", resolve, { once: true });
  });
}

window.animepipePreview = { errors };
window.animepipePreview.ready = audioReady()
  .then(start)
  .catch((err) => {
    showError(err && err.message ? err.message : err);
    throw err;
  });
