// The PRT viewer: loads a .glb written by scripts/export.py and shades every PRT mesh with the
// maths of docs/export.md in a ShaderMaterial. Left drag moves the first Point or Spot light (in
// the plane facing the camera; a Spot keeps its aim); right drag orbits, the wheel zooms.
//
// URL parameters (positions in Blender's coordinates, Z up, metres):
//   model=URL           the .glb (default ../out/demo.glb)
//   camera=x,y,z        camera position (default: the file's camera, else a view of the scene)
//   target=x,y,z        where the camera looks (default 0,0,0 or the file camera's direction)
//   fov=deg             vertical field of view (default: the file's camera, else 40)
//   light=x,y,z         position of the first Point or Spot light (default: as exported)
//   width=px&height=px  canvas size (default: the window)
//   pixelRatio=k        render at k × that size (default: the screen's device pixel ratio)
//   background=transparent | world   (default world: the World's colour)
//   marker=0            hide the light's marker (a small sphere of the light's radius)
//   ui=0                hide the status line
//   bench=N             time N frames (the light moved each time) into window.prtInfo.frameMs
// When a frame with these parameters is on the canvas, window.prtReady is true (and
// window.prtInfo describes what was loaded); a failure sets window.prtError.

import * as THREE from "three";
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { MAX_LIGHTS, MAX_AREAS, AREA_SIDES, vertexShader, fragmentShader } from "./shader.js";

const params = new URLSearchParams(window.location.search);
const status = document.getElementById("status");

function vec(name) {
  const text = params.get(name);
  if (text === null) return null;
  const v = text.split(",").map(Number);
  if (v.length !== 3 || v.some((x) => !Number.isFinite(x))) throw new Error(`URL parameter ${name} must be x,y,z`);
  return new THREE.Vector3(v[0], v[2], -v[1]); // Blender (x, y, z) → glTF (x, z, −y)
}

function number(name, fallback) {
  const text = params.get(name);
  if (text === null) return fallback;
  const v = Number(text);
  if (!Number.isFinite(v) || v <= 0) throw new Error(`URL parameter ${name} must be a positive number`);
  return v;
}

// Per-vertex PRT data of one primitive → a float texture, and the triangle attributes that let a
// fragment interpolate any number of coefficients (docs/export.md: attributes are linear per triangle).
// A texture bake (uvName: three.js's name of its TEXCOORD) takes no names: its coefficients are in
// its atlas (atlasTexture), and its UVs go along as prtUv.
function prtGeometry(geometry, names, uvName = null) {
  const count = geometry.attributes.position.count;
  const slots = names.length;
  const width = 4096;
  const rows = Math.max(1, Math.ceil((count * slots) / width));
  const data = new Float32Array(width * rows * 4);
  names.forEach((name, s) => {
    const attr = geometry.attributes[name.toLowerCase()];
    if (!attr || attr.itemSize !== 4) throw new Error(`primitive lacks ${name}`);
    for (let v = 0; v < count; v++) {
      const o = (v * slots + s) * 4;
      data[o] = attr.getX(v); data[o + 1] = attr.getY(v); data[o + 2] = attr.getZ(v); data[o + 3] = attr.getW(v);
    }
  });
  const texture = new THREE.DataTexture(data, width, rows, THREE.RGBAFormat, THREE.FloatType);
  texture.needsUpdate = true;
  const index = geometry.index ? geometry.index.array : Array.from({ length: count }, (_, i) => i);
  const flat = new THREE.BufferGeometry();
  const tri = new Float32Array(index.length * 3);
  const bary = new Float32Array(index.length * 3);
  for (let c = 0; c < index.length; c++) {
    const t = c - (c % 3);
    tri.set([index[t], index[t + 1], index[t + 2]], c * 3);
    bary[c * 3 + (c % 3)] = 1;
  }
  if (uvName && !geometry.attributes[uvName]) throw new Error(`primitive lacks its texture bake's UV map (${uvName})`);
  for (const [key, from] of [["position", "position"], ["normal", "normal"], ["uv", "uv"], ["prtUv", uvName]]) {
    const attr = from && geometry.attributes[from];
    if (!attr) continue;
    const out = new Float32Array(index.length * attr.itemSize);
    for (let c = 0; c < index.length; c++) {
      for (let k = 0; k < attr.itemSize; k++) out[c * attr.itemSize + k] = attr.getComponent(index[c], k);
    }
    flat.setAttribute(key, new THREE.BufferAttribute(out, attr.itemSize));
  }
  for (const key of ["uv", "prtUv"]) {
    if (!flat.attributes[key]) flat.setAttribute(key, new THREE.BufferAttribute(new Float32Array(index.length * 2), 2));
  }
  flat.setAttribute("prtTri", new THREE.BufferAttribute(tri, 3));
  flat.setAttribute("prtBary", new THREE.BufferAttribute(bary, 3));
  return { flat, texture, width };
}

// A Spot's cone constants for the shader: (cos(S/2), 1/((1 − cos(S/2))·b), 1), a hard edge as 1e30
// (docs/export.md, "A Spot light").
function spotCone(size, blend) {
  const cosHalf = Math.cos(0.5 * Math.min(Math.max(size, 0), Math.PI));
  const width = (1 - cosHalf) * Math.min(Math.max(blend, 0), 1);
  return new THREE.Vector3(cosHalf, width > 1e-30 ? 1 / width : 1e30, 1);
}

function coefficients(list, nn) {
  return Array.from({ length: nn }, (_, i) => new THREE.Vector3(...(list[i] || [0, 0, 0])));
}

async function main() {
  const width = number("width", window.innerWidth);
  const height = number("height", window.innerHeight);
  const transparent = params.get("background") === "transparent";
  if (transparent) { // the page's grey would show through
    document.documentElement.style.background = document.body.style.background = "transparent";
  }
  if (params.get("ui") === "0") status.style.display = "none";
  // No multisampling: in this Chromium's software WebGL it left dark dots along some triangle
  // edges (centroid interpolation did not cure it). Edges are smoothed by rendering at
  // pixelRatio × the canvas size instead (URL pixelRatio=2 in the tests: 2×2 supersampling).
  const renderer = new THREE.WebGLRenderer({ antialias: false, alpha: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(number("pixelRatio", window.devicePixelRatio || 1));
  renderer.setSize(width, height);
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  renderer.toneMapping = THREE.NoToneMapping;
  document.body.appendChild(renderer.domElement);

  const url = params.get("model") || "../out/demo.glb";
  const gltf = await new GLTFLoader().loadAsync(url);
  const json = gltf.parser.json;
  const root = (json.extras || {}).prt;
  if (!root) throw new Error(`${url} has no extras.prt: export it with scripts/export.py`);
  const scene = gltf.scene;
  scene.updateMatrixWorld(true);

  // Point and Spot lights: the nodes whose KHR light has extras.prt.kind "point" or "spot"
  const lights = [];
  const lightDefs = ((json.extensions || {}).KHR_lights_punctual || {}).lights || [];
  for (const [object, assoc] of gltf.parser.associations) {
    if (assoc.nodes === undefined || !object.isObject3D) continue;
    const node = json.nodes[assoc.nodes];
    const ref = (node.extensions || {}).KHR_lights_punctual;
    if (!ref) continue;
    const extras = (lightDefs[ref.light].extras || {}).prt || {};
    if (extras.kind !== "point" && extras.kind !== "spot") continue;
    if (lights.length >= MAX_LIGHTS) { console.warn(`PRT viewer: light ${node.name} left out (at most ${MAX_LIGHTS})`); continue; }
    const phi = new THREE.Vector3(...extras.color).multiplyScalar(extras.power / (2 * Math.PI));
    // a Spot shines along its node's world −Z (as KHR_lights_punctual; extras.prt.axis says the same)
    const axis = new THREE.Vector3().setFromMatrixColumn(object.matrixWorld, 2).normalize().negate();
    lights.push({ object, name: node.name, kind: extras.kind, radius: extras.radius, soft: extras.soft_falloff ? 1 : 0, phi, axis,
                  cone: extras.kind === "spot" ? spotCone(extras.spot_size, extras.spot_blend) : new THREE.Vector3(),
                  position: object.getWorldPosition(new THREE.Vector3()) });
  }
  // Area lights: the scene's extras.prt.area_lights (they have no node; vertices in glTF's frame)
  const sceneExtras = (json.scenes[json.scene || 0].extras || {}).prt || {};
  const areas = (sceneExtras.area_lights || []).filter((a) => a.vertices && a.vertices.length <= AREA_SIDES);
  if (areas.length > MAX_AREAS) console.warn(`PRT viewer: ${areas.length - MAX_AREAS} Area light(s) left out (at most ${MAX_AREAS})`);
  areas.splice(MAX_AREAS);
  const areaVerts = Array.from({ length: MAX_AREAS * AREA_SIDES }, () => new THREE.Vector3());
  areas.forEach((a, i) => a.vertices.forEach((v, j) => areaVerts[i * AREA_SIDES + j].set(...v)));
  const lightAt = vec("light");
  if (lightAt && lights.length) lights[0].position.copy(lightAt);

  // Texture bakes: each atlas (extras.prt.atlas, RGBA float32 or float16, first row at v = 0) as a float texture
  const atlases = new Map();
  for (const [index, meshDef] of (json.meshes || []).entries()) {
    const atlas = ((meshDef.extras || {}).prt || {}).atlas;
    if (!atlas) continue;
    const bytes = await gltf.parser.getDependency("bufferView", atlas.bufferView);
    const half = atlas.component_type === "float16";
    const data = new (half ? Uint16Array : Float32Array)(bytes.slice(0), 0, atlas.width * atlas.height * 4);
    const texture = new THREE.DataTexture(data, atlas.width, atlas.height, THREE.RGBAFormat,
                                          half ? THREE.HalfFloatType : THREE.FloatType);
    texture.needsUpdate = true;
    atlases.set(index, texture);
  }
  // a tile's (scale, offset) per slot, in the order of the slots (attributes, then shells)
  const tileUniform = (meta, names) => names.map((name) => {
    const tile = meta.atlas.tiles[name];
    return new THREE.Vector4(tile.scale[0], tile.scale[1], tile.offset[0], tile.offset[1]);
  });
  const uvAttribute = (texcoord) => (texcoord === "TEXCOORD_0" ? "uv" : `uv${Number(texcoord.slice(9))}`);

  // PRT meshes: replace their materials by the PRT shader
  const materials = [];
  const prtMeshes = [];
  const prtTextureMeshes = [];
  scene.traverse((object) => {
    if (!object.isMesh) return;
    const assoc = gltf.parser.associations.get(object);
    if (!assoc || assoc.meshes === undefined) return;
    const meshDef = json.meshes[assoc.meshes];
    const meta = (meshDef.extras || {}).prt;
    let nodeIndex = assoc.nodes;
    for (let o = object; nodeIndex === undefined && o; o = o.parent) {
      const a = gltf.parser.associations.get(o);
      if (a && a.nodes !== undefined) nodeIndex = a.nodes;
    }
    const nodePrt = nodeIndex !== undefined ? ((json.nodes[nodeIndex].extras || {}).prt) : null;
    if (!meta || !nodePrt) return;
    const names = meta.attributes.concat(...(meta.shell_attributes || []));
    const textured = meta.target === "TEXTURE";
    if (textured && !atlases.has(assoc.meshes)) throw new Error(`mesh ${meshDef.name} is baked to a texture but has no atlas`);
    const geometry = prtGeometry(object.geometry, textured ? [] : names, textured ? uvAttribute(meta.texcoord) : null);
    const { flat, width: texWidth } = geometry;
    const texture = textured ? atlases.get(assoc.meshes) : geometry.texture;
    const stored = (meta.shell_attributes || []).length;
    const nn = meta.order * meta.order;
    const source = object.material;
    const distantModel = root.light_model === "DISTANT";
    const material = new THREE.ShaderMaterial({
      glslVersion: THREE.GLSL3,
      vertexShader,
      // the bounce term (docs/export.md, Λ_bounce) exists only where the ∞ direct shell is stored apart
      fragmentShader: fragmentShader({ order: meta.order, channels: meta.channels, shells: meta.shells, stored,
                                       bounce: meta.shells > 1 && stored === meta.shells, texture: textured }),
      uniforms: {
        uPrt: { value: texture },
        uTile: { value: textured ? tileUniform(meta, names) : [] },
        uPrtWidth: { value: texWidth },
        // DISTANT: the Suns and World, the Area lights at the centre, and (below, per fragment) the
        // Point and Spot lights re-projected at the centre
        uDistant: { value: distantModel ? coefficients(nodePrt.shared, nn).map((c, i) => c.add(new THREE.Vector3(...((nodePrt.areas || [])[i] || [0, 0, 0]))))
                                        : coefficients(nodePrt.distant, nn) },
        uAreaCount: { value: distantModel ? 0 : areas.length },
        uAreaSides: { value: Array.from({ length: MAX_AREAS }, (_, i) => (areas[i] ? areas[i].vertices.length : 0)) },
        uAreaVerts: { value: areaVerts },
        uAreaNormal: { value: Array.from({ length: MAX_AREAS }, (_, i) => new THREE.Vector3(...(areas[i] ? areas[i].normal : [0, 0, 1]))) },
        uAreaRadiance: { value: Array.from({ length: MAX_AREAS }, (_, i) => new THREE.Vector3(...(areas[i] ? areas[i].radiance : [0, 0, 0]))) },
        uWindow: { value: nodePrt.window_factors },
        uLightCount: { value: lights.length },
        uLightPos: { value: Array.from({ length: MAX_LIGHTS }, () => new THREE.Vector3()) },
        uLightPhi: { value: Array.from({ length: MAX_LIGHTS }, (_, i) => (lights[i] ? lights[i].phi : new THREE.Vector3())) },
        uLightRadius: { value: Array.from({ length: MAX_LIGHTS }, (_, i) => (lights[i] ? lights[i].radius : 0)) },
        uLightSoft: { value: Array.from({ length: MAX_LIGHTS }, (_, i) => (lights[i] ? lights[i].soft : 0)) },
        uLightAxis: { value: Array.from({ length: MAX_LIGHTS }, (_, i) => (lights[i] ? lights[i].axis : new THREE.Vector3(0, -1, 0))) },
        uLightCone: { value: Array.from({ length: MAX_LIGHTS }, (_, i) => (lights[i] ? lights[i].cone : new THREE.Vector3())) },
        uDistantModel: { value: distantModel },
        uCenter: { value: new THREE.Vector3(...nodePrt.center) },
        uKnots: { value: meta.shell_knots || [1.0] },
        uColor: { value: source && source.color ? source.color.clone() : new THREE.Color(1, 1, 1) },
        uMap: { value: source && source.map ? source.map : null },
        uHasMap: { value: Boolean(source && source.map) },
      },
    });
    object.geometry = flat;
    object.material = material;
    materials.push(material);
    prtMeshes.push(object.name || meshDef.name);
    if (textured) prtTextureMeshes.push(object.name || meshDef.name);
  });
  if (!prtMeshes.length) throw new Error(`${url} has no PRT mesh`);

  const world = sceneExtras.world;
  const background = new THREE.Color(0, 0, 0);
  if (world) background.setRGB(...world[0].map((v) => v / Math.sqrt(4 * Math.PI)), THREE.LinearSRGBColorSpace);
  renderer.setClearColor(background, transparent ? 0 : 1);

  // camera: URL, else the file's camera, else a view of the scene's bounding box
  let camera;
  const fileCamera = gltf.cameras && gltf.cameras[0];
  const eye = vec("camera");
  const aim = vec("target");
  const fov = number("fov", fileCamera && !eye ? fileCamera.fov : 40);
  camera = new THREE.PerspectiveCamera(fov, width / height, 0.01, 1000);
  const box = new THREE.Box3().setFromObject(scene);
  const centre = box.getCenter(new THREE.Vector3());
  if (eye) {
    camera.position.copy(eye);
    camera.lookAt(aim || new THREE.Vector3());
  } else if (fileCamera) {
    fileCamera.updateMatrixWorld(true);
    camera.position.copy(fileCamera.getWorldPosition(new THREE.Vector3()));
    camera.quaternion.copy(fileCamera.getWorldQuaternion(new THREE.Quaternion()));
  } else {
    const size = box.getSize(new THREE.Vector3()).length();
    camera.position.copy(centre).add(new THREE.Vector3(0.6, 0.5, 0.8).multiplyScalar(size));
    camera.lookAt(centre);
  }
  const orbitTarget = aim || (fileCamera && !eye
    ? camera.position.clone().add(camera.getWorldDirection(new THREE.Vector3()).multiplyScalar(camera.position.distanceTo(centre)))
    : eye ? new THREE.Vector3() : centre);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.copy(orbitTarget);
  controls.mouseButtons = { LEFT: null, MIDDLE: THREE.MOUSE.DOLLY, RIGHT: THREE.MOUSE.ROTATE };
  controls.update();

  // a small marker at the first light
  const marker = new THREE.Mesh(new THREE.SphereGeometry(1, 16, 8), new THREE.MeshBasicMaterial({ color: 0xfff2cc }));
  if (lights.length && params.get("marker") !== "0") {
    marker.scale.setScalar(Math.max(lights[0].radius, 0.02));
    scene.add(marker);
  }

  function render() {
    for (const material of materials) {
      lights.forEach((light, i) => material.uniforms.uLightPos.value[i].copy(light.position));
    }
    if (lights.length) marker.position.copy(lights[0].position);
    renderer.render(scene, camera);
  }
  controls.addEventListener("change", render);

  // drag the light: in the plane through it that faces the camera
  const ray = new THREE.Raycaster();
  const plane = new THREE.Plane();
  const hit = new THREE.Vector3();
  let dragging = false;
  const pointer = (event) => {
    const rect = renderer.domElement.getBoundingClientRect();
    return new THREE.Vector2(((event.clientX - rect.left) / rect.width) * 2 - 1,
                             -((event.clientY - rect.top) / rect.height) * 2 + 1);
  };
  renderer.domElement.addEventListener("pointerdown", (event) => {
    if (event.button !== 0 || !lights.length) return;
    dragging = true;
    plane.setFromNormalAndCoplanarPoint(camera.getWorldDirection(new THREE.Vector3()), lights[0].position);
    renderer.domElement.setPointerCapture(event.pointerId);
  });
  renderer.domElement.addEventListener("pointermove", (event) => {
    if (!dragging) return;
    ray.setFromCamera(pointer(event), camera);
    if (ray.ray.intersectPlane(plane, hit)) {
      lights[0].position.copy(hit);
      render();
      const p = lights[0].position;
      status.textContent = `light at ${p.x.toFixed(2)}, ${(-p.z).toFixed(2)}, ${p.y.toFixed(2)} (Blender)`;
    }
  });
  renderer.domElement.addEventListener("pointerup", () => { dragging = false; });

  render();
  await new Promise((resolve) => requestAnimationFrame(() => { render(); resolve(); }));
  let frameMs = null;
  const bench = Math.floor(number("bench", 0));
  if (bench > 0 && lights.length) {
    const gl = renderer.getContext();
    const start = lights[0].position.clone();
    const pixel = new Uint8Array(4);
    const t0 = performance.now();
    for (let i = 0; i < bench; i++) {
      lights[0].position.copy(start).add(new THREE.Vector3(0.01 * (i + 1), 0, 0));
      render();
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, pixel); // waits for the frame
    }
    frameMs = (performance.now() - t0) / bench;
    lights[0].position.copy(start);
    render();
  }
  window.prtInfo = { model: url, meshes: prtMeshes, textureMeshes: prtTextureMeshes, lights: lights.map((l) => l.name), lightKinds: lights.map((l) => l.kind), areas: areas.map((a) => a.name),
                     layoutVersions: root.layout_versions, lightModel: root.light_model, width, height, frameMs };
  // for tests and scripts: the first light in Blender coordinates, and where it is on the canvas
  window.prtLightPosition = () => (lights.length ? [lights[0].position.x, -lights[0].position.z, lights[0].position.y] : null);
  window.prtLightOnCanvas = () => {
    if (!lights.length) return null;
    const p = lights[0].position.clone().project(camera); // in CSS pixels of the canvas
    return [(p.x + 1) / 2 * width, (1 - p.y) / 2 * height];
  };
  status.textContent = `${prtMeshes.length} PRT meshes, ${lights.length} Point or Spot light(s): drag with the left button to move the light, right button to orbit`;
  window.prtReady = true;
}

main().catch((error) => {
  window.prtError = String(error && error.message ? error.message : error);
  status.textContent = `error: ${window.prtError}`;
  console.error(error);
});
