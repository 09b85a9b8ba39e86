// The per-vertex distances of scene.glb, for the hover read-out: services/picture/glb.py writes each
// colour-coded surface unwelded, with its vertices' distances as the custom attribute _DISTANCE and
// _EXCLUDED = 1 where a vertex has none.

const GLB_MAGIC = 0x46546c67;
const WIDTH = { SCALAR: 1, VEC2: 2, VEC3: 3, VEC4: 4 };

export function surfaceDistances(buffer) {
  const view = new DataView(buffer);
  if (view.getUint32(0, true) !== GLB_MAGIC) throw new Error("not a binary glTF");
  const jsonLength = view.getUint32(12, true);
  const gltf = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 20, jsonLength)));
  const binStart = 20 + jsonLength + 8;
  const floats = (index) => {
    const accessor = gltf.accessors[index];
    const bufferView = gltf.bufferViews[accessor.bufferView];
    const start = binStart + (bufferView.byteOffset || 0) + (accessor.byteOffset || 0);
    const count = accessor.count * WIDTH[accessor.type];
    return new Float32Array(buffer.slice(start, start + 4 * count));
  };
  const surfaces = {};
  for (const node of gltf.nodes) {
    if (node.mesh === undefined) continue;
    const primitive = gltf.meshes[node.mesh].primitives[0];
    const a = primitive.attributes;
    if (a._DISTANCE === undefined) continue;
    surfaces[node.name] = { positions: floats(a.POSITION), distance: floats(a._DISTANCE),
      excluded: a._EXCLUDED !== undefined ? floats(a._EXCLUDED) : null };
  }
  return { surfaces, extras: gltf.asset.extras || {} };
}

// The distance at the vertex of ``surface`` nearest to ``p`` ({x, y, z}, model coordinates), and how far
// that vertex is; null where the vertex has no distance (excluded).
export function nearest(surface, p) {
  const { positions, distance, excluded } = surface;
  let best = -1;
  let bestSq = Infinity;
  for (let i = 0, n = distance.length; i < n; i++) {
    const dx = positions[3 * i] - p.x;
    const dy = positions[3 * i + 1] - p.y;
    const dz = positions[3 * i + 2] - p.z;
    const sq = dx * dx + dy * dy + dz * dz;
    if (sq < bestSq) { bestSq = sq; best = i; }
  }
  if (best < 0) return null;
  return { value: excluded && excluded[best] ? null : distance[best], gap: Math.sqrt(bestSq), index: best };
}
