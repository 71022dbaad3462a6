// A three.js view of a MuJoCo model, several instances side by side: one "lane" per instance,
// each a copy of the model's geoms (plane, sphere, capsule, ellipsoid, cylinder, box) placed
// from data.geom_xpos / geom_xmat of that instance's state, and each shown in its own
// viewport of the canvas (left to right) by a camera that follows the instance's body. The
// floor and a red post marking a position along x (the goal pace) are in every viewport. A
// lane may be a ghost (grey, translucent). Returns null where the browser has no WebGL.
import * as THREE from 'three';

const PLANE = 0, SPHERE = 2, CAPSULE = 3, ELLIPSOID = 4, CYLINDER = 5, BOX = 6;

function floorTexture() {
  const c = document.createElement('canvas');
  c.width = c.height = 128;
  const g = c.getContext('2d');
  for (let i = 0; i < 2; i++) {
    for (let j = 0; j < 2; j++) {
      g.fillStyle = (i + j) % 2 ? '#9aa59a' : '#c9d3c9';
      g.fillRect(64 * i, 64 * j, 64, 64);
    }
  }
  const t = new THREE.CanvasTexture(c);
  t.wrapS = t.wrapT = THREE.RepeatWrapping;
  t.repeat.set(80, 80);
  return t;
}

function geometry(type, size) {
  switch (type) {
    case PLANE:
      return new THREE.PlaneGeometry(2 * (size[0] || 40), 2 * (size[1] || 40));
    case SPHERE:
      return new THREE.SphereGeometry(size[0], 20, 14);
    case CAPSULE:
      // three's capsule runs along y; MuJoCo's along the geom's z.
      return new THREE.CapsuleGeometry(size[0], 2 * size[1], 8, 16).rotateX(Math.PI / 2);
    case ELLIPSOID:
      return new THREE.SphereGeometry(1, 20, 14).scale(size[0], size[1], size[2]);
    case CYLINDER:
      return new THREE.CylinderGeometry(size[0], size[0], 2 * size[1], 20).rotateX(Math.PI / 2);
    case BOX:
      return new THREE.BoxGeometry(2 * size[0], 2 * size[1], 2 * size[2]);
    default:
      return null;
  }
}

// `lanes`: [{ ghost }] (default: one plain lane). The floor is drawn once.
export function createView(canvas, model, followBody, lanes = [{}]) {
  let renderer;
  try {
    renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  } catch {
    return null;
  }
  renderer.setSize(canvas.width, canvas.height, false);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color('#e8eef4');
  const gap = 4; // pixels between viewports
  const vw = (canvas.width - gap * (lanes.length - 1)) / lanes.length;
  // One camera per lane, seeing layer 0 (floor, post, lights) and its lane's layer.
  const cameras = lanes.map((_, i) => {
    const camera = new THREE.PerspectiveCamera(45, vw / canvas.height, 0.05, 200);
    camera.up.set(0, 0, 1);
    camera.layers.enable(i + 1);
    return camera;
  });
  scene.add(new THREE.HemisphereLight('#ffffff', '#667066', 1.6));
  const sun = new THREE.DirectionalLight('#ffffff', 1.6);
  sun.position.set(1, -2, 4);
  scene.add(sun);

  const types = model.geom_type;
  const sizes = model.geom_size;
  const rgba = model.geom_rgba;
  const ghostMaterial = new THREE.MeshStandardMaterial({
    color: '#7d8590', roughness: 0.8, transparent: true, opacity: 0.55,
  });
  const laneMeshes = lanes.map((lane, li) => {
    const meshes = [];
    for (let g = 0; g < model.ngeom; g++) {
      const geo = geometry(types[g], [sizes[3 * g], sizes[3 * g + 1], sizes[3 * g + 2]]);
      if (!geo || (types[g] === PLANE && li > 0)) {
        meshes.push(null);
        continue;
      }
      let material;
      if (types[g] === PLANE) {
        material = new THREE.MeshStandardMaterial({ map: floorTexture(), roughness: 1 });
      } else if (lane.ghost) {
        material = ghostMaterial;
      } else {
        material = new THREE.MeshStandardMaterial({
          color: new THREE.Color(rgba[4 * g], rgba[4 * g + 1], rgba[4 * g + 2]),
          roughness: 0.6,
        });
      }
      const mesh = new THREE.Mesh(geo, material);
      mesh.matrixAutoUpdate = false;
      mesh.visible = false;
      if (types[g] !== PLANE) mesh.layers.set(li + 1);
      scene.add(mesh);
      meshes.push(mesh);
    }
    return meshes;
  });
  const followed = lanes.map(() => [0, 0]); // x, y of the followed body per lane

  // The goal-pace post: a thin red slab across the cheetah's plane.
  const post = new THREE.Mesh(
    new THREE.BoxGeometry(0.03, 1.0, 1.2),
    new THREE.MeshStandardMaterial({ color: '#c62828', transparent: true, opacity: 0.45 }),
  );
  post.position.set(0, 0, 0.6);
  post.visible = false;
  scene.add(post);

  // Places lane `i` from `data` (qpos already propagated, e.g. by mj_forward).
  function place(i, data) {
    const xpos = data.geom_xpos;
    const xmat = data.geom_xmat;
    laneMeshes[i].forEach((mesh, g) => {
      if (!mesh) return;
      const r = (k) => xmat[9 * g + k];
      mesh.matrix.set(
        r(0), r(1), r(2), xpos[3 * g],
        r(3), r(4), r(5), xpos[3 * g + 1],
        r(6), r(7), r(8), xpos[3 * g + 2],
        0, 0, 0, 1,
      );
      mesh.visible = true;
    });
    const b = data.xpos;
    followed[i] = [b[3 * followBody], b[3 * followBody + 1]];
  }

  // The goal-pace post at x (null hides it).
  function marker(x) {
    post.visible = x !== null && Number.isFinite(x);
    if (post.visible) post.position.x = x;
  }

  // Renders every lane in its viewport, its camera following the lane's body.
  function render() {
    renderer.setScissorTest(false);
    renderer.setClearColor('#ffffff');
    renderer.clear();
    renderer.setScissorTest(true);
    cameras.forEach((camera, i) => {
      const [x, y] = followed[i];
      camera.position.set(x + 0.4, y - 3.2, 1.0);
      camera.lookAt(x, y, 0.45);
      const left = i * (vw + gap);
      renderer.setViewport(left, 0, vw, canvas.height);
      renderer.setScissor(left, 0, vw, canvas.height);
      renderer.render(scene, camera);
    });
  }

  // One lane: place and render.
  function draw(data) {
    place(0, data);
    render();
  }
  return { place, marker, render, draw };
}
