// gpmap3d viewer: draws the scene embedded in <script id="gpmap-data"> with three.js.
// Positions are float32 relative to data.offset (metres); variances in m^2. Faces and
// cells arrive sorted by variance (a face by the largest of its corners), so a variance
// threshold is a prefix of each: the slider sets the draw ranges by binary search.
(function () {
  'use strict';

  const data = JSON.parse(document.getElementById('gpmap-data').textContent);
  const el = (id) => document.getElementById(id);

  function decode(a) {
    const bin = atob(a.b64);
    const bytes = new Uint8Array(bin.length);
    for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
    if (a.dtype === 'float32') return new Float32Array(bytes.buffer);
    if (a.dtype === 'uint32') return new Uint32Array(bytes.buffer);
    if (a.dtype === 'uint8') return bytes;
    throw new Error('gpmap3d viewer: unknown dtype ' + a.dtype);
  }

  // Number of sorted keys <= t.
  function countBelow(keys, t) {
    let lo = 0, hi = keys.length;
    while (lo < hi) {
      const mid = (lo + hi) >>> 1;
      if (keys[mid] <= t) lo = mid + 1; else hi = mid;
    }
    return lo;
  }

  const A = {};
  for (const name in data.arrays) A[name] = decode(data.arrays[name]);
  const lut = decode(data.colormap);  // (256, 3) uint8
  const [sLo, sHi] = data.sigma_range;

  function colours(variance) {
    const out = new Float32Array(3 * variance.length);
    const span = sHi > sLo ? sHi - sLo : 1;
    for (let i = 0; i < variance.length; i++) {
      const s = Math.sqrt(Math.max(variance[i], 0));
      const k = Math.round(255 * Math.min(Math.max((s - sLo) / span, 0), 1));
      out[3 * i] = lut[3 * k] / 255;
      out[3 * i + 1] = lut[3 * k + 1] / 255;
      out[3 * i + 2] = lut[3 * k + 2] / 255;
    }
    return out;
  }

  // ------------------------------------------------------------------ three.js scene
  const canvas = el('view');
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setSize(window.innerWidth, window.innerHeight);
  renderer.setClearColor(new THREE.Color(data.background), 1);
  const scene = new THREE.Scene();
  const camera = new THREE.PerspectiveCamera(45, window.innerWidth / window.innerHeight, 1e-4, 1e4);
  camera.up.set(0, 0, 1);  // world z is up
  scene.add(camera);
  scene.add(new THREE.AmbientLight(0xffffff, 0.45));
  const headlight = new THREE.DirectionalLight(0xffffff, 0.75);
  headlight.position.set(0.3, 0.6, 1);
  camera.add(headlight);

  const box = new THREE.Box3();  // of the mesh and the cells: the camera frames these
  const layers = {};

  const nFaces = A.faces.length / 3;
  let faceKeys = new Float32Array(0);
  if (nFaces > 0) {
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(A.vertices, 3));
    g.setAttribute('color', new THREE.BufferAttribute(colours(A.vertex_variance), 3));
    g.setIndex(new THREE.BufferAttribute(A.faces, 1));
    g.computeVertexNormals();
    const mat = new THREE.MeshLambertMaterial({ vertexColors: true, side: THREE.DoubleSide });
    layers.mesh = new THREE.Mesh(g, mat);
    scene.add(layers.mesh);
    g.computeBoundingBox();
    box.union(g.boundingBox);
    faceKeys = new Float32Array(nFaces);
    const f = A.faces, vv = A.vertex_variance;
    for (let i = 0; i < nFaces; i++) {
      faceKeys[i] = Math.max(vv[f[3 * i]], vv[f[3 * i + 1]], vv[f[3 * i + 2]]);
    }
  }
  const nCells = A.cell_variance.length;
  if (nCells > 0) {
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(A.cells, 3));
    g.setAttribute('color', new THREE.BufferAttribute(colours(A.cell_variance), 3));
    const mat = new THREE.PointsMaterial({ size: data.cell_size, vertexColors: true });
    layers.cells = new THREE.Points(g, mat);
    scene.add(layers.cells);
    g.computeBoundingBox();
    box.union(g.boundingBox);
  }
  const nOrigins = A.origins.length / 3;
  if (nOrigins > 0) {
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.BufferAttribute(A.origins, 3));
    const group = new THREE.Group();
    group.add(new THREE.Points(g, new THREE.PointsMaterial({
      color: 0xff3b30, size: 9, sizeAttenuation: false })));
    group.add(new THREE.Line(g, new THREE.LineBasicMaterial({ color: 0xff9f94 })));
    layers.origins = group;
    scene.add(group);
    g.computeBoundingBox();
    if (box.isEmpty()) box.copy(g.boundingBox);
  }
  if (box.isEmpty()) box.set(new THREE.Vector3(-1, -1, -1), new THREE.Vector3(1, 1, 1));
  const centre = box.getCenter(new THREE.Vector3());
  const radius = Math.max(box.getSize(new THREE.Vector3()).length() / 2, 1e-3);
  const axes = new THREE.AxesHelper(radius * 0.25);
  axes.position.copy(box.min);
  layers.axes = axes;
  scene.add(axes);

  const dist = radius / Math.sin((camera.fov * Math.PI) / 360) * 1.05;
  const dir = new THREE.Vector3(1, -1.3, 0.9).normalize();
  camera.position.copy(centre).addScaledVector(dir, dist);
  camera.near = dist / 1000;
  camera.far = dist * 100;
  camera.updateProjectionMatrix();

  let pending = false;
  function render() {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => {
      pending = false;
      renderer.render(scene, camera);
    });
  }
  // A context lost and restored (GPU process restart) comes back blank: draw again.
  canvas.addEventListener('webglcontextrestored', render);
  const controls = new THREE.OrbitControls(camera, renderer.domElement);
  controls.target.copy(centre);
  controls.update();
  controls.addEventListener('change', render);
  window.addEventListener('resize', () => {
    camera.aspect = window.innerWidth / window.innerHeight;
    camera.updateProjectionMatrix();
    renderer.setSize(window.innerWidth, window.innerHeight);
    render();
  });

  // ------------------------------------------------------------------ panels
  const fmtNum = (x) => (x === 0 ? '0' : Math.abs(x) >= 0.01 && Math.abs(x) < 1e4
    ? x.toPrecision(3) : x.toExponential(2));
  const sigmaText = (v) => fmtNum(1e3 * Math.sqrt(v)) + ' mm';

  el('title').textContent = data.title;
  document.title = data.title;
  for (const note of data.notes) {
    const p = document.createElement('p');
    p.className = 'note';
    p.textContent = note;
    el('notes').appendChild(p);
  }
  const table = el('params');
  for (const key in data.parameters) {
    const row = table.insertRow();
    row.insertCell().textContent = key;
    const v = data.parameters[key];
    row.insertCell().textContent = typeof v === 'number' ? v.toLocaleString('en') : String(v);
  }
  el('cells-label').textContent = data.cells_label;
  el('n-origins').textContent = nOrigins
    ? nOrigins + ' scan origins (joined in scan order)' : 'no scan origins recorded';

  const bar = el('colourbar');
  const ctx = bar.getContext('2d');
  for (let x = 0; x < bar.width; x++) {
    const k = Math.round((255 * x) / (bar.width - 1));
    ctx.fillStyle = 'rgb(' + lut[3 * k] + ',' + lut[3 * k + 1] + ',' + lut[3 * k + 2] + ')';
    ctx.fillRect(x, 0, 1, bar.height);
  }
  el('bar-lo').textContent = fmtNum(1e3 * sLo);
  el('bar-mid').textContent = fmtNum(1e3 * (sLo + sHi) / 2);
  el('bar-hi').textContent = fmtNum(1e3 * sHi) + ' mm';

  // ------------------------------------------------------------------ the threshold
  const [vLo, vHi] = data.variance_range;
  const slider = el('threshold');
  const S = Number(slider.max);
  let threshold = Infinity, drawnFaces = nFaces, drawnCells = nCells;
  function thresholdAt(s) {
    if (s >= S || !(vHi > vLo)) return Infinity;
    if (s <= 0) return vLo;  // exactly: pow(10, log10(x)) may round below x
    const a = Math.log10(vLo), b = Math.log10(vHi);
    return Math.pow(10, a + ((b - a) * s) / S);
  }
  function applyThreshold() {
    threshold = thresholdAt(Number(slider.value));
    drawnFaces = countBelow(faceKeys, threshold);
    drawnCells = countBelow(A.cell_variance, threshold);
    if (layers.mesh) layers.mesh.geometry.setDrawRange(0, 3 * drawnFaces);
    if (layers.cells) layers.cells.geometry.setDrawRange(0, drawnCells);
    el('threshold-value').textContent = threshold === Infinity ? 'all (no threshold)'
      : '≤ ' + threshold.toExponential(2) + ' m² (σ ≤ ' + sigmaText(threshold) + ')';
    el('drawn').textContent = drawnFaces.toLocaleString('en') + ' of ' +
      nFaces.toLocaleString('en') + ' triangles, ' + drawnCells.toLocaleString('en') +
      ' of ' + nCells.toLocaleString('en') + ' cells drawn';
    render();
  }
  slider.disabled = !(vHi > vLo);
  slider.addEventListener('input', applyThreshold);
  for (const name of ['mesh', 'cells', 'origins', 'axes']) {
    const box = el('show-' + name);
    if (!layers[name]) { box.disabled = true; box.checked = false; continue; }
    box.addEventListener('change', () => { layers[name].visible = box.checked; render(); });
  }
  applyThreshold();

  // For tests and scripts: what is drawn, and a promise of the next frame.
  window.gpmapViewer = {
    ready: true,
    threshold: () => threshold,
    drawn: () => ({ faces: drawnFaces, cells: drawnCells, nFaces, nCells, nOrigins }),
    frame: () => new Promise((r) => requestAnimationFrame(() => requestAnimationFrame(r))),
  };
})();
