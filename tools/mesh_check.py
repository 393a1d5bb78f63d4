#!/usr/bin/env python3
"""Measures what a lighter sees in exnb's mesh frames, as JSON (one record per file).

    tools/mesh_check.py OUT/<scene>.####.ply [...]

Per file: vertices and triangles; vertices outside the domain box (the header's `comment
domain`); vertex normals more than 60° off, and pointing against, the area-weighted mean of their
triangles' normals (vertices whose triangles all have no area are left out: they are never
shaded); the mean dihedral angle between triangles sharing an edge, over triangles more than 1.5
cells from the box (a roughness: facet rows and crests raise it); and the connected pieces (over
a sequence, pieces that blink in and out show as jumps).
"""

import json
import math
import struct
import sys


def read(path):
    data = open(path, "rb").read()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        sys.exit(f"tools/mesh_check.py: {path}: not a PLY file")
    end += len("end_header\n")
    nv = nf = 0
    props, domain, element = [], None, None
    for line in data[:end].decode("ascii", "replace").splitlines():
        w = line.split()
        if w[:1] == ["element"]:
            element = w[1]
            if element == "vertex":
                nv = int(w[2])
            elif element == "face":
                nf = int(w[2])
        elif w[:2] == ["property", "float"] and element == "vertex":
            props.append(w[2])
        elif w[:2] == ["comment", "domain"]:
            domain = [float(x) for x in w[2:8]]
    if props[:6] != ["x", "y", "z", "nx", "ny", "nz"] or domain is None:
        sys.exit(f"tools/mesh_check.py: {path}: not an exnb mesh frame")
    k = len(props)
    verts = [struct.unpack_from(f"<{k}f", data, end + i * 4 * k) for i in range(nv)]
    off = end + nv * 4 * k
    tris = [struct.unpack_from("<III", data, off + i * 13 + 1) for i in range(nf)]
    return verts, tris, domain


def cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def unit(n):
    length = math.sqrt(sum(c * c for c in n))
    return tuple(c / length for c in n) if length > 0 else (0.0, 0.0, 0.0)


def measure(path):
    verts, tris, domain = read(path)
    lo, hi = domain[:3], domain[3:]
    face = []
    mean = [[0.0, 0.0, 0.0] for _ in verts]
    for t in tris:
        a, b, c = (verts[i][:3] for i in t)
        n = cross([b[j] - a[j] for j in range(3)], [c[j] - a[j] for j in range(3)])
        face.append(unit(n))
        for i in t:
            for j in range(3):
                mean[i][j] += n[j]
    over60 = inward = 0
    for v, m in zip(verts, mean):
        m = unit(m)
        if m == (0.0, 0.0, 0.0):
            continue
        c = sum(v[3 + j] * m[j] for j in range(3))
        over60 += c < 0.5
        inward += c < 0.0
    outside = sum(1 for v in verts if any(v[j] < lo[j] - 1e-6 or v[j] > hi[j] + 1e-6 for j in range(3)))
    # Cell size: the box's shortest side over its cells is unknown here; the mean edge length of
    # the mesh stands for it (marching tetrahedra edges are about a cell).
    edges = {}
    total, count = 0.0, 0
    for f, t in enumerate(tris):
        for k in range(3):
            a, b = t[k], t[(k + 1) % 3]
            edges.setdefault((min(a, b), max(a, b)), []).append(f)
            total += math.dist(verts[a][:3], verts[b][:3])
            count += 1
    cell = total / count if count else 0.0
    margin = 1.5 * cell

    def away(t):
        return all(all(lo[j] + margin < verts[i][j] < hi[j] - margin for j in range(3)) for i in t)

    angles = []
    for fs in edges.values():
        if len(fs) == 2 and away(tris[fs[0]]) and away(tris[fs[1]]):
            c = sum(face[fs[0]][j] * face[fs[1]][j] for j in range(3))
            angles.append(math.degrees(math.acos(max(-1.0, min(1.0, c)))))
    # Pieces: connected components over shared vertices.
    parent = list(range(len(verts)))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for t in tris:
        a = root(t[0])
        for i in t[1:]:
            b = root(i)
            if a != b:
                parent[b] = a
    used = {i for t in tris for i in t}
    pieces = len({root(i) for i in used})
    return {
        "file": path,
        "vertices": len(verts),
        "triangles": len(tris),
        "outside_box": outside,
        "normals_over_60deg": over60,
        "normals_inward": inward,
        "mean_dihedral_deg": sum(angles) / len(angles) if angles else None,
        "pieces": pieces,
        "cell_estimate_m": cell,
    }


def main():
    if len(sys.argv) < 2 or sys.argv[1] in ("-h", "--help"):
        print(__doc__)
        sys.exit(0 if len(sys.argv) > 1 else 2)
    for path in sys.argv[1:]:
        print(json.dumps(measure(path)))


if __name__ == "__main__":
    main()
