// A three.js view of a MuJoCo model: one mesh per geom (plane, sphere, capsule, ellipsoid,
// cylinder, box), placed from data.geom_xpos / geom_xmat after each step; the camera
// follows a body. Returns null where the browser has no WebGL.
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

export function createView(canvas, model, followBody) {
  let renderer;
  try {
    renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
  } catch {
    return null;
  }
  renderer.setSize(canvas.width, canvas.height, false);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color('#e8eef4');
  const camera = new THREE.PerspectiveCamera(45, canvas.width / canvas.height, 0.05, 100);
  camera.up.set(0, 0, 1);
  scene.add(new THREE.HemisphereLight('#ffffff', '#667066', 1.6));
  const sun = new THREE.DirectionalLight('#ffffff', 1.6);
  sun.position.set(1, -2, 4);
  scene.add(sun);

  const types = model.geom_type;
  const sizes = model.geom_size;
  const rgba = model.geom_rgba;
  const meshes = [];
  for (let g = 0; g < model.ngeom; g++) {
    const geo = geometry(types[g], [sizes[3 * g], sizes[3 * g + 1], sizes[3 * g + 2]]);
    if (!geo) {
      meshes.push(null);
      continue;
    }
    const material =
      types[g] === PLANE
        ? new THREE.MeshStandardMaterial({ map: floorTexture(), roughness: 1 })
        : new THREE.MeshStandardMaterial({
            color: new THREE.Color(rgba[4 * g], rgba[4 * g + 1], rgba[4 * g + 2]),
            roughness: 0.6,
          });
    const mesh = new THREE.Mesh(geo, material);
    mesh.matrixAutoUpdate = false;
    scene.add(mesh);
    meshes.push(mesh);
  }

  function draw(data) {
    const xpos = data.geom_xpos;
    const xmat = data.geom_xmat;
    meshes.forEach((mesh, g) => {
      if (!mesh) return;
      const r = (k) => xmat[9 * g + k];
      mesh.matrix.set(
        r(0), r(1), r(2), xpos[3 * g],
        r(3), r(4), r(5), xpos[3 * g + 1],
        r(6), r(7), r(8), xpos[3 * g + 2],
        0, 0, 0, 1,
      );
    });
    const b = data.xpos;
    const [x, y] = [b[3 * followBody], b[3 * followBody + 1]];
    camera.position.set(x + 0.4, y - 3.2, 1.0);
    camera.lookAt(x, y, 0.45);
    renderer.render(scene, camera);
  }
  return { draw };
}
