#!/usr/bin/python3
"""Writes the reference .vdb files the tests read, with the real OpenVDB (Debian's python3-openvdb
and vdb_tool, which tools/install-test-deps.sh installs).

Usage: /usr/bin/python3 tools/make_reference_vdbs.py OUT_DIR

The files (what tests/vdb_input.rs and tests/vdb_output.rs expect of them):
  sphere_ls.vdb        FloatGrid `surface`, level set, sphere radius 1 at the origin, voxel 0.1,
                       half width 3 voxels, OpenVDB's default compression (blosc + active mask)
  sphere_ls_zip.vdb    the same grid re-saved by vdb_tool with codec=zip (OpenVDB keeps only the
                       active mask for level sets)
  sphere_ls_half.vdb   the same grid saved as half floats
  vel_vec3f.vdb        Vec3SGrid `vel`, contravariant relative, voxel 0.1, four voxels (see VEL)
  vel_vec3f_half.vdb   the same, half floats
  multi.vdb            `surface`, `vel` and a fog FloatGrid `density` (1 - r/6 for voxel radius
                       r < 6) with file metadata creator_note, frame = 7, dt = 0.04
  tiles.vdb            FloatGrid `tile`: an active 128³ tile at the origin (2), an 8³ tile at
                       (200,0,0) (3), a voxel (300,0,0) = 4
  translated.vdb       FloatGrid `shifted`, voxel 0.1, translated by (1,2,3), voxel (0,0,0) = 5
  density_fog_zip.vdb  the fog grid `density` re-saved with zip

Only OpenVDB writes these bytes; the script decides what goes in them. Files are written to a
temporary name and renamed, so a killed run leaves no half-written file.
"""
import math
import os
import subprocess
import sys

import pyopenvdb as vdb

VEL = [((0, 0, 0), (1.0, 2.0, 3.0)), ((1, 2, 3), (-1.5, 0.25, 4.0)),
       ((10, -5, 7), (0.5, 0.5, 0.5)), ((-100, 40, 3), (9.0, 8.0, 7.0))]


def sphere():
    g = vdb.createLevelSetSphere(radius=1.0, center=(0, 0, 0), voxelSize=0.1, halfWidth=3.0)
    g.name = "surface"
    return g


def vel():
    g = vdb.Vec3SGrid()
    g.name = "vel"
    g.transform = vdb.createLinearTransform(voxelSize=0.1)
    g.vectorType = vdb.VectorType.CONTRAVARIANT_RELATIVE
    acc = g.getAccessor()
    for ijk, v in VEL:
        acc.setValueOn(ijk, v)
    return g


def density():
    g = vdb.FloatGrid()
    g.name = "density"
    g.gridClass = vdb.GridClass.FOG_VOLUME
    g.transform = vdb.createLinearTransform(voxelSize=0.1)
    acc = g.getAccessor()
    for i in range(-6, 7):
        for j in range(-6, 7):
            for k in range(-6, 7):
                r = math.sqrt(i * i + j * j + k * k)
                if r < 6:
                    acc.setValueOn((i, j, k), 1.0 - r / 6.0)
    return g


def tiles():
    g = vdb.FloatGrid()
    g.name = "tile"
    g.fill((0, 0, 0), (127, 127, 127), 2.0, True)
    g.fill((200, 0, 0), (207, 7, 7), 3.0, True)
    g.getAccessor().setValueOn((300, 0, 0), 4.0)
    return g


def translated():
    g = vdb.FloatGrid()
    g.name = "shifted"
    t = vdb.createLinearTransform(voxelSize=0.1)
    t.translate((1.0, 2.0, 3.0))
    g.transform = t
    g.getAccessor().setValueOn((0, 0, 0), 5.0)
    return g


def save(out, name, grids, metadata=None, half=False):
    if half:
        for g in grids:
            g.saveFloatAsHalf = True
    tmp = os.path.join(out, "." + name + ".tmp")
    if metadata:
        vdb.write(tmp, grids=grids, metadata=metadata)
    else:
        vdb.write(tmp, grids=grids)
    os.replace(tmp, os.path.join(out, name))


def resave_zip(out, src, dst):
    tmp = os.path.join(out, "." + dst + ".tmp.vdb")
    subprocess.run(["vdb_tool", "-read", os.path.join(out, src), "-write", "codec=zip", tmp],
                   check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.replace(tmp, os.path.join(out, dst))


def main():
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        sys.exit(2)
    out = sys.argv[1]
    os.makedirs(out, exist_ok=True)
    save(out, "sphere_ls.vdb", [sphere()])
    resave_zip(out, "sphere_ls.vdb", "sphere_ls_zip.vdb")
    save(out, "sphere_ls_half.vdb", [sphere()], half=True)
    save(out, "vel_vec3f.vdb", [vel()])
    save(out, "vel_vec3f_half.vdb", [vel()], half=True)
    save(out, "multi.vdb", [sphere(), vel(), density()],
         metadata={"creator_note": "vdbcheck", "frame": 7, "dt": 0.04})
    save(out, "tiles.vdb", [tiles()])
    save(out, "translated.vdb", [translated()])
    save(out, "density_fog_zip.vdb", [density()])
    resave_zip(out, "density_fog_zip.vdb", "density_fog_zip.vdb")


if __name__ == "__main__":
    main()
