#!/usr/bin/env python3
"""Measures what a lighter sees in exnb's mesh frames, as JSON (one record per file).

Per file: vertices and triangles; vertices outside the domain box (the header's `comment
domain`); vertex normals more than 60° off, and pointing against, the area-weighted mean of their
triangles' normals (vertices whose triangles all have no area are left out: they are never
shaded); the mean dihedral angle between triangles sharing an edge, over triangles more than 1.5
cells from the box (a roughness: facet rows and crests raise it); and the connected pieces.

Given two or more frames (in time order), each file after the first also gets the pieces that
appeared and vanished since the one before. A piece is followed by its own motion: every vertex
of the earlier frame is moved by its velocity (the file's `vx vy vz`) over the frames' time apart
(`comment time`, or `--dt SECONDS`), and the cells those moved vertices fall in, grown by one cell
each way, are where the earlier liquid went. A later piece none of whose vertices lies there
(or within a quarter of the vertex's travel over the frame) appeared; an earlier piece none of
whose moved vertices lies in the later frame's cells (grown and widened the same way) vanished. A piece that splits off or merges is neither. Counts are given whole and
for small pieces (under 100 vertices: drops of about two cells across or less).

    tools/mesh_check.py [--dt SECONDS] OUT/<scene>.####.ply [...]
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
    props, domain, element, time = [], None, None, None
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
        elif w[:2] == ["comment", "time"]:
            time = float(w[2])
    if props[:6] != ["x", "y", "z", "nx", "ny", "nz"] or domain is None:
        sys.exit(f"tools/mesh_check.py: {path}: not an exnb mesh frame")
    k = len(props)
    verts = [struct.unpack_from(f"<{k}f", data, end + i * 4 * k) for i in range(nv)]
    off = end + nv * 4 * k
    tris = [struct.unpack_from("<III", data, off + i * 13 + 1) for i in range(nf)]
    velocity = [props.index(c) for c in ("vx", "vy", "vz")] if "vz" in props else None
    return verts, tris, domain, time, velocity


def cross(u, v):
    return (u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0])


def unit(n):
    length = math.sqrt(sum(c * c for c in n))
    return tuple(c / length for c in n) if length > 0 else (0.0, 0.0, 0.0)


def measure(path):
    verts, tris, domain, time, velocity = read(path)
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
    used = sorted({i for t in tris for i in t})
    piece_of = {i: root(i) for i in used}
    pieces = len(set(piece_of.values()))
    frame = {
        "verts": verts,
        "piece_of": piece_of,
        "cell": cell,
        "time": time,
        "velocity": velocity,
    }
    return frame, {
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


SMALL_PIECE = 100


def moved(frame, i, dt, cell):
    """Vertex `i` of `frame` moved by its velocity for `dt`: the cell (of size `cell`) it falls
    in, and the velocity (zero where the file has none)."""
    v, vel = frame["verts"][i], frame["velocity"]
    u = [v[vel[j]] for j in range(3)] if vel else [0.0, 0.0, 0.0]
    return [math.floor((v[j] + u[j] * dt) / cell) for j in range(3)], u


def occupied(frame, dt, cell):
    """The cells (of size `cell`) the frame's vertices fall in after moving for `dt`, grown by one
    cell each way."""
    cells = set()
    for i in frame["piece_of"]:
        c, _ = moved(frame, i, dt, cell)
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    cells.add((c[0] + dx, c[1] + dy, c[2] + dz))
    return cells


def unmatched(frame, dt, interval, cells, cell):
    """Per piece of `frame` (moved for `dt`) whether none of its vertices lies in `cells` (or
    within a quarter of its travel over `interval` of them), and its vertex count."""
    seen, size = {}, {}
    for i, r in frame["piece_of"].items():
        size[r] = size.get(r, 0) + 1
        if seen.get(r):
            continue
        c, u = moved(frame, i, dt, cell)
        k = math.ceil(TRAVEL_SLACK * math.sqrt(sum(x * x for x in u)) * interval / cell)
        seen[r] = any(
            (c[0] + dx, c[1] + dy, c[2] + dz) in cells
            for dx in range(-k, k + 1)
            for dy in range(-k, k + 1)
            for dz in range(-k, k + 1)
        )
    return [size[r] for r in size if not seen[r]]


# How much of a vertex's travel over the frame its predicted position may be off by (the grid's
# velocity at a vertex is not the piece's path: it bends, and a film sliding on a wall slows).
TRAVEL_SLACK = 0.25


def blinks(before, after, dt):
    """Pieces of `after` that appeared and pieces of `before` that vanished between them."""
    cell = max(before["cell"], after["cell"])
    appeared = unmatched(after, 0.0, dt, occupied(before, dt, cell), cell)
    vanished = unmatched(before, dt, dt, occupied(after, 0.0, cell), cell)
    small = lambda sizes: sum(1 for n in sizes if n < SMALL_PIECE)
    return {
        "appeared": len(appeared),
        "vanished": len(vanished),
        "appeared_small": small(appeared),
        "vanished_small": small(vanished),
    }


def main():
    args = sys.argv[1:]
    if not args or args[0] in ("-h", "--help"):
        print(__doc__)
        sys.exit(0 if args else 2)
    dt = None
    if args[0] == "--dt":
        if len(args) < 2:
            sys.exit("tools/mesh_check.py: --dt needs a number of seconds")
        dt, args = float(args[1]), args[2:]
    previous = None
    for path in args:
        frame, record = measure(path)
        if previous is not None:
            step = dt
            if step is None and frame["time"] is not None and previous["time"] is not None:
                step = frame["time"] - previous["time"]
            if step is None:
                sys.exit(f"tools/mesh_check.py: {path}: no `comment time` to follow pieces by: give --dt SECONDS")
            if previous["velocity"] is None:
                sys.exit(f"tools/mesh_check.py: {path}: the mesh has no vx vy vz to follow pieces by")
            record.update(blinks(previous, frame, step))
        print(json.dumps(record))
        previous = frame


if __name__ == "__main__":
    main()
