#!/usr/bin/env python3
"""Renders one exnb frame to an image with Blender (headless, Cycles on the CPU).

    tools/render.py FRAME [-o OUT.png] [--size 640x360] [--samples 32] [--obstacles FILE]
                    [--motion-blur] [--fps 30]

FRAME is any file a run writes:
  * `<scene>.<frame>.vdb`: the `surface` grid, meshed by Blender's own Volume to Mesh (what a
    lighter who loads the VDB sees);
  * `<scene>.<frame>.ply`: exnb's surface mesh, with its normals;
  * `<scene>.<frame>.particles.ply`: the particles as spheres of their radius, the ballistic
    ones (spray) white.
`--motion-blur` blurs a PLY frame (mesh or particles) over half a frame at `--fps` (default 30)
by its per-vertex velocity (`vx vy vz`, m/s), which it gives Cycles as the `velocity`
attribute; a VDB frame's mesh (Blender's Volume to Mesh) carries no velocity and is not blurred.
Obstacles come from a `collision` grid: the frame's own, else the one in `--obstacles`, else
the VDB of the same frame number beside a PLY frame (a moving obstacle's pose then), else the
first two frames of the same scene (static obstacles are written there only).
The camera frames the simulation box (from the VDB's `domain_min`/`domain_max` metadata or the
PLY's `comment domain` line), drawn as a thin frame; exnb's y-up is Blender's z-up. The image is
PNG, JPEG or BMP by its extension, written atomically.

Run it with any Python: it starts `blender -b` on itself (Debian's `blender` package is enough).
"""

import math
import os
import struct
import subprocess
import sys

USAGE = ("usage: tools/render.py FRAME [-o OUT.png] [--size WxH] [--samples N] [--obstacles FILE]"
         " [--motion-blur] [--fps N]")


def parse_args(argv):
    """The options as a dict; exits 2 with a message on bad input."""
    opts = {"out": None, "size": (640, 360), "samples": 32, "obstacles": None,
            "motion_blur": False, "fps": 30.0}
    frame = None
    i = 0
    while i < len(argv):
        a = argv[i]
        if a == "--motion-blur":
            opts["motion_blur"] = True
            i += 1
            continue
        if a in ("-o", "--out", "--size", "--samples", "--obstacles", "--fps"):
            if i + 1 >= len(argv):
                fail(f"{a} needs a value\n{USAGE}")
            v = argv[i + 1]
            if a in ("-o", "--out"):
                opts["out"] = v
            elif a == "--size":
                try:
                    w, h = (int(x) for x in v.lower().split("x"))
                    assert 8 <= w <= 8192 and 8 <= h <= 8192
                except (ValueError, AssertionError):
                    fail(f"--size {v}: expected WIDTHxHEIGHT, each 8 to 8192 pixels")
                opts["size"] = (w, h)
            elif a == "--fps":
                try:
                    fps = float(v)
                    assert 1.0 <= fps <= 1000.0
                except (ValueError, AssertionError):
                    fail(f"--fps {v}: expected frames per second, 1 to 1000 (the scene's time.fps)")
                opts["fps"] = fps
            elif a == "--samples":
                if not v.isdigit() or not 1 <= int(v) <= 4096:
                    fail(f"--samples {v}: expected 1 to 4096")
                opts["samples"] = int(v)
            else:
                opts["obstacles"] = v
            i += 2
        elif a in ("-h", "--help"):
            print(__doc__)
            sys.exit(0)
        elif frame is None and not a.startswith("-"):
            frame = a
            i += 1
        else:
            fail(f"unexpected argument `{a}`\n{USAGE}")
    if frame is None:
        fail(USAGE)
    if not os.path.isfile(frame):
        fail(f"{frame}: no such file")
    if opts["out"] is None:
        opts["out"] = os.path.splitext(frame)[0] + ".png"
    ext = os.path.splitext(opts["out"])[1].lower()
    if ext not in (".png", ".jpg", ".jpeg", ".bmp"):
        fail(f"-o {opts['out']}: expected a .png, .jpg or .bmp file")
    out_dir = os.path.dirname(os.path.abspath(opts["out"]))
    if os.path.isdir(opts["out"]):
        fail(f"-o {opts['out']}: is a directory: name the picture file")
    if not os.path.isdir(out_dir):
        fail(f"-o {opts['out']}: the directory {out_dir} does not exist: create it first")
    if not os.access(out_dir, os.W_OK | os.X_OK):
        fail(f"-o {opts['out']}: cannot write in {out_dir}: choose a writable directory")
    opts["frame"] = frame
    return opts


def fail(msg):
    print(f"tools/render.py: {msg}", file=sys.stderr)
    sys.exit(2)


# --- reading what exnb wrote (standard library only) -------------------------------------------


class Reader:
    def __init__(self, data, path):
        self.data, self.at, self.path = data, 0, path

    def take(self, n):
        if self.at + n > len(self.data):
            fail(f"{self.path}: truncated OpenVDB file")
        b = self.data[self.at:self.at + n]
        self.at += n
        return b

    def u32(self):
        return struct.unpack("<I", self.take(4))[0]

    def i64(self):
        return struct.unpack("<q", self.take(8))[0]

    def string(self):
        return self.take(self.u32()).decode("utf-8", "replace")


def vdb_grids(path):
    """{grid name: metadata dict} of an OpenVDB file (vec3d values as tuples)."""
    with open(path, "rb") as f:
        data = f.read()
    r = Reader(data, path)
    if r.take(8) != b" BDV\0\0\0\0":
        fail(f"{path}: not an OpenVDB file")
    version = r.u32()
    r.take(8)  # library version
    offsets = r.take(1)[0]
    r.take(36)  # uuid
    if version < 222 or not offsets:
        fail(f"{path}: OpenVDB format {version} without grid offsets is not read here")
    for _ in range(r.u32()):  # file metadata
        r.string(), r.string(), r.take(r.u32())
    grids = {}
    for _ in range(r.u32()):
        name = r.string()
        r.string()  # type
        r.string()  # instance parent
        pos, _block, end = r.i64(), r.i64(), r.i64()
        g = Reader(data, path)
        g.at = pos
        g.u32()  # compression
        meta = {}
        for _ in range(g.u32()):
            key, kind, value = g.string(), g.string(), g.take(g.u32())
            if kind == "vec3d" and len(value) == 24:
                meta[key] = struct.unpack("<3d", value)
            elif kind == "string":
                meta[key] = value.decode("utf-8", "replace")
        meta["__index_to_world"] = index_axes(g)
        grids[name.split("\x1e")[0]] = meta
        r.at = end
    return grids


def index_axes(g):
    """The world vectors of a grid's three index axes (one voxel each), from the transform that
    follows its metadata: OpenVDB's scale-translate maps store the translation then the scale,
    an AffineMap its 4x4 matrix (row vectors: world = index * M)."""
    kind = g.string()
    if kind in ("UniformScaleTranslateMap", "ScaleTranslateMap", "UniformScaleMap", "ScaleMap"):
        if kind.endswith("TranslateMap"):
            g.take(24)  # translation
        s = struct.unpack("<3d", g.take(24))
        return ((s[0], 0.0, 0.0), (0.0, s[1], 0.0), (0.0, 0.0, s[2]))
    if kind == "AffineMap":
        m = struct.unpack("<16d", g.take(128))
        return tuple(tuple(m[4 * i + j] for j in range(3)) for i in range(3))
    return None


def ply_header(path):
    """The header lines of a PLY file and the offset of its body."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        fail(f"{path}: not a PLY file")
    return data[:end].decode("ascii", "replace").splitlines(), end + len("end_header\n"), data


def z_up(frame):
    """Whether `frame` was written z up (`output.up = "z"`): the VDB's `up_axis` metadata, or
    the PLY header's `comment up z`."""
    if frame.endswith(".vdb"):
        return str(vdb_grids(frame).get("surface", {}).get("up_axis", "y")) == "z"
    lines, _, _ = ply_header(frame)
    return "comment up z" in lines


def ply_domain(lines):
    for l in lines:
        w = l.split()
        if w[:2] == ["comment", "domain"] and len(w) == 8:
            v = [float(x) for x in w[2:]]
            return tuple(v[:3]), tuple(v[3:])
    return None


def read_particles(path):
    """Positions, velocities (m/s; zero where the file has none), radius, ballistic flags and
    domain of an exnb particle PLY, or of a mesh PLY's vertices."""
    lines, body, data = ply_header(path)
    n, props, element = 0, [], None
    for l in lines:
        w = l.split()
        if w[:1] == ["element"]:
            element = w[1] if len(w) > 1 else None
            if element == "vertex":
                n = int(w[2])
        elif w[:1] == ["property"] and element == "vertex" and len(w) == 3:
            props.append((w[1], w[2]))
    sizes = {"float": "f", "uchar": "B", "uint": "I", "int": "i"}
    fmt = "<" + "".join(sizes[t] for t, _ in props)
    names = [p for _, p in props]
    step = struct.calcsize(fmt)
    if len(data) - body < n * step or not {"x", "y", "z"} <= set(names):
        fail(f"{path}: not an exnb particle file")
    pos, vel, ballistic, radius = [], [], [], 0.0
    ix, iy, iz = names.index("x"), names.index("y"), names.index("z")
    iv = [names.index(n) for n in ("vx", "vy", "vz")] if {"vx", "vy", "vz"} <= set(names) else None
    ir = names.index("radius") if "radius" in names else None
    ib = names.index("ballistic") if "ballistic" in names else None
    for k in range(n):
        rec = struct.unpack_from(fmt, data, body + k * step)
        pos.append((rec[ix], rec[iy], rec[iz]))
        vel.append(tuple(rec[i] for i in iv) if iv else (0.0, 0.0, 0.0))
        ballistic.append(bool(rec[ib]) if ib is not None else False)
        if ir is not None:
            radius = rec[ir]
    return pos, vel, radius, ballistic, ply_domain(lines)


def sibling_collision(frame):
    """A file beside `frame` of the same scene holding a `collision` grid: the VDB of the same
    frame number (a moving obstacle's pose at that frame), else the scene's first frames (static
    obstacles are written in the first two only, whatever `output.start_frame` numbers them)."""
    d, base = os.path.split(frame)
    parts = base.split(".")
    scene = parts[0]
    own = [parts[1]] if len(parts) > 2 and parts[1].isdigit() else []
    numbered = sorted(
        n.split(".")[1] for n in os.listdir(d or ".")
        if n.startswith(scene + ".") and n.endswith(".vdb") and n.count(".") == 2
        and n.split(".")[1].isdigit())
    for n in own + numbered[:2]:
        p = os.path.join(d, f"{scene}.{n}.vdb")
        if os.path.isfile(p) and "collision" in vdb_grids(p):
            return p
    return None


# --- inside Blender ------------------------------------------------------------------------------


def material(bpy, name, color, roughness, alpha=1.0):
    m = bpy.data.materials.new(name)
    m.use_nodes = True
    bsdf = m.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    bsdf.inputs["Roughness"].default_value = roughness
    bsdf.inputs["Alpha"].default_value = alpha
    return m


def points_tree(bpy, radius, mat, keep_spray):
    """A geometry-nodes tree turning a mesh's vertices into spheres of `radius` in `mat`: those
    whose `spray` attribute is set (keep_spray) or the others."""
    tree = bpy.data.node_groups.new("points", "GeometryNodeTree")
    tree.inputs.new("NodeSocketGeometry", "Geometry")
    tree.outputs.new("NodeSocketGeometry", "Geometry")
    gin = tree.nodes.new("NodeGroupInput")
    gout = tree.nodes.new("NodeGroupOutput")
    flag = tree.nodes.new("GeometryNodeInputNamedAttribute")
    flag.data_type = "FLOAT"
    flag.inputs["Name"].default_value = "spray"
    split = tree.nodes.new("GeometryNodeSeparateGeometry")
    split.domain = "POINT"
    points = tree.nodes.new("GeometryNodeMeshToPoints")
    points.inputs["Radius"].default_value = max(radius, 1e-4)
    setmat = tree.nodes.new("GeometryNodeSetMaterial")
    setmat.inputs["Material"].default_value = mat
    # The node has one output per data type: the float's.
    tree.links.new(next(o for o in flag.outputs if o.type == "VALUE"), split.inputs["Selection"])
    tree.links.new(gin.outputs["Geometry"], split.inputs["Geometry"])
    kept = split.outputs["Selection" if keep_spray else "Inverted"]
    tree.links.new(kept, points.inputs["Mesh"])
    tree.links.new(points.outputs["Points"], setmat.inputs["Geometry"])
    tree.links.new(setmat.outputs["Geometry"], gout.inputs["Geometry"])
    return tree


def set_velocity(mesh, vel):
    """Gives `mesh` its vertices' velocities (m/s) as the `velocity` attribute, which Cycles
    blurs by when motion blur is on."""
    a = mesh.attributes.new("velocity", "FLOAT_VECTOR", "POINT")
    a.data.foreach_set("vector", [c for v in vel for c in v])


def volume_mesh(bpy, path, grid, name, mat, root):
    """A mesh object of `grid` in the VDB at `path`, by Blender's Volume to Mesh modifier.
    Blender 3.4 draws it half a voxel along each index axis off where OpenVDB's own mesher
    (`convertToQuads`) and exnb's PLY put it (a ball at 32 cells: its mesh's centre 1/64 m off on
    every axis); the volume object is moved back by that half voxel (the modifier keeps the
    volume's placement relative to the mesh object, so moving the mesh would change nothing)."""
    vol = bpy.data.volumes.new(name + "_volume")
    vol.filepath = os.path.abspath(path)
    vobj = bpy.data.objects.new(name + "_volume", vol)
    bpy.context.scene.collection.objects.link(vobj)
    vobj.parent = root
    vobj.hide_render = True
    mesh = bpy.data.meshes.new(name)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.parent = root
    mod = obj.modifiers.new("to_mesh", "VOLUME_TO_MESH")
    mod.object = vobj
    mod.grid_name = grid
    mod.resolution_mode = "GRID"
    mod.threshold = 0.0
    mod.use_smooth_shade = True
    axes = vdb_grids(path).get(grid, {}).get("__index_to_world")
    if axes:
        vobj.location = tuple(-0.5 * sum(axes[i][j] for i in range(3)) for j in range(3))
    obj.data.materials.append(mat)
    return obj


def clip_to_box(bpy, obj, domain, root):
    """Cuts `obj` at the simulation box: the `surface` grid's band runs a tile past the walls
    (so the free surface meets them cleanly), and what lies past them is not liquid."""
    lo, hi = domain
    box = bpy.data.meshes.new("clip")
    verts = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    box.from_pydata(verts, [], faces)
    cut = bpy.data.objects.new("clip", box)
    bpy.context.scene.collection.objects.link(cut)
    cut.parent = root
    cut.hide_render = True
    mod = obj.modifiers.new("clip", "BOOLEAN")
    mod.operation = "INTERSECT"
    mod.solver = "EXACT"
    mod.object = cut


def render_in_blender(opts):
    import bpy

    frame = opts["frame"]
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    root = bpy.data.objects.new("exnb", None)  # y up → z up
    scene.collection.objects.link(root)
    root.rotation_euler = (math.pi / 2, 0.0, 0.0)
    water = material(bpy, "liquid", (0.05, 0.28, 0.62), 0.12)
    stone = material(bpy, "obstacle", (0.55, 0.52, 0.48), 0.6)
    domain = None
    objects = []
    collision = None
    if frame.endswith(".vdb"):
        grids = vdb_grids(frame)
        if "surface" not in grids:
            fail(f"{frame}: no `surface` grid (output.grids must list it)")
        m = grids["surface"]
        if "domain_min" in m and "domain_max" in m:
            domain = (m["domain_min"], m["domain_max"])
        objects.append(volume_mesh(bpy, frame, "surface", "liquid", water, root))
        if "collision" in grids:
            collision = frame
    elif frame.endswith(".particles.ply"):
        pos, vel, radius, ballistic, domain = read_particles(frame)
        mesh = bpy.data.meshes.new("particles")
        mesh.from_pydata(pos, [], [])
        mesh.attributes.new("spray", "FLOAT", "POINT").data.foreach_set(
            "value", [float(b) for b in ballistic])
        set_velocity(mesh, vel)
        # Spray (the ballistic particles, `spray` = 1) apart, in its own material: a point
        # cloud takes one material, so each kind is an object of its own.
        spray = material(bpy, "spray", (0.9, 0.93, 0.95), 0.3)
        for name, mat, keep_spray in (("particles", water, False), ("spray", spray, True)):
            obj = bpy.data.objects.new(name, mesh)
            scene.collection.objects.link(obj)
            obj.parent = root
            obj.modifiers.new("points", "NODES").node_group = points_tree(
                bpy, radius, mat, keep_spray)
            objects.append(obj)
    elif frame.endswith(".ply"):
        lines, _, _ = ply_header(frame)
        domain = ply_domain(lines)
        before = set(bpy.data.objects)
        bpy.ops.import_mesh.ply(filepath=os.path.abspath(frame))
        _, vel, _, _, _ = read_particles(frame)
        for obj in set(bpy.data.objects) - before:
            obj.parent = root
            obj.data.materials.append(water)
            if len(obj.data.vertices) == len(vel):
                set_velocity(obj.data, vel)
            for p in obj.data.polygons:
                p.use_smooth = True
            objects.append(obj)
    else:
        fail(f"{frame}: expected a .vdb, .ply or .particles.ply file")
    collision = collision or opts["obstacles"] or sibling_collision(frame)
    if collision:
        if "collision" not in vdb_grids(collision):
            fail(f"--obstacles {collision}: no `collision` grid")
        solid = volume_mesh(bpy, collision, "collision", "obstacles", stone, root)
        # The collision grid is the solid's distance, negative inside: its mesh is the obstacle.
        objects.append(solid)
    if z_up(frame):
        # Written z up (`output.up = "z"`): what was loaded is turned back into exnb's y-up
        # axes under the root (which turns everything z up), and so is the box.
        turned = bpy.data.objects.new("z_up", None)
        scene.collection.objects.link(turned)
        turned.parent = root
        turned.rotation_euler = (-math.pi / 2, 0.0, 0.0)
        for obj in [o for o in bpy.data.objects if o.parent == root and o != turned]:
            obj.parent = turned
        if domain is not None:
            a, b = ([p[0], p[2], -p[1]] for p in domain)
            domain = (tuple(map(min, a, b)), tuple(map(max, a, b)))
    bpy.context.view_layer.update()
    if domain is None:
        # Frame what was loaded.
        pts = []
        deps = bpy.context.evaluated_depsgraph_get()
        for obj in objects:
            ev = obj.evaluated_get(deps)
            for c in ev.bound_box:
                v = ev.matrix_world @ __import__("mathutils").Vector(c)
                pts.append((v.x, v.z, -v.y))
        if not pts:
            fail(f"{frame}: nothing to render")
        domain = (tuple(min(p[a] for p in pts) for a in range(3)),
                  tuple(max(p[a] for p in pts) for a in range(3)))
    if frame.endswith(".vdb"):
        clip_to_box(bpy, objects[0], domain, root)
    add_domain_frame(bpy, domain, root)
    place_camera_and_lights(bpy, domain, opts)
    render(bpy, opts)


def add_domain_frame(bpy, domain, root):
    """The simulation box as thin dark edges."""
    lo, hi = domain
    verts = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    edges = [(a, b) for a in range(8) for b in range(a + 1, 8)
             if bin(a ^ b).count("1") == 1]
    mesh = bpy.data.meshes.new("domain")
    mesh.from_pydata(verts, edges, [])
    obj = bpy.data.objects.new("domain", mesh)
    bpy.context.scene.collection.objects.link(obj)
    obj.parent = root
    size = max(hi[a] - lo[a] for a in range(3))
    obj.modifiers.new("skin", "SKIN")
    for v in mesh.skin_vertices[0].data:
        v.radius = (0.002 * size, 0.002 * size)
    obj.data.materials.append(material(bpy, "frame", (0.08, 0.08, 0.08), 0.8))
    # A floor under the box.
    floor = bpy.data.meshes.new("floor")
    m = 2.0 * size
    c = [(lo[0] + hi[0]) / 2, (lo[2] + hi[2]) / 2]
    floor.from_pydata([(c[0] - m, lo[1] - 1e-3, c[1] - m), (c[0] + m, lo[1] - 1e-3, c[1] - m),
                       (c[0] + m, lo[1] - 1e-3, c[1] + m), (c[0] - m, lo[1] - 1e-3, c[1] + m)],
                      [], [(0, 1, 2, 3)])
    fobj = bpy.data.objects.new("floor", floor)
    bpy.context.scene.collection.objects.link(fobj)
    fobj.parent = root
    fobj.data.materials.append(material(bpy, "floor", (0.6, 0.6, 0.6), 0.9))


def place_camera_and_lights(bpy, domain, opts):
    import mathutils

    lo, hi = domain
    # exnb (x, y, z) is Blender (x, −z, y).
    corners = [mathutils.Vector((x, -z, y)) for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
               for z in (lo[2], hi[2])]
    centre = sum(corners, mathutils.Vector()) / 8
    cam_data = bpy.data.cameras.new("camera")
    cam_data.lens = 50.0
    cam = bpy.data.objects.new("camera", cam_data)
    bpy.context.scene.collection.objects.link(cam)
    w, h = opts["size"]
    # The lens's angle spans the image's longer side.
    t_long = math.tan(cam_data.angle / 2)
    tan_x = t_long if w >= h else t_long * w / h
    tan_y = t_long if h > w else t_long * h / w
    # A three-quarter view from the front, a little above the box, as close as keeps every
    # corner of the box in the picture.
    direction = mathutils.Vector((0.45, -1.0, 0.45)).normalized()
    rot = (-direction).to_track_quat("-Z", "Y")
    right, up = rot @ mathutils.Vector((1, 0, 0)), rot @ mathutils.Vector((0, 1, 0))
    distance = 0.0
    for c in corners:
        d = c - centre
        along = d.dot(direction)
        distance = max(distance, along + abs(d.dot(right)) / tan_x,
                       along + abs(d.dot(up)) / tan_y)
    cam.location = centre + 1.08 * distance * direction
    cam.rotation_euler = rot.to_euler()
    bpy.context.scene.camera = cam
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.data.energy = 3.0
    sun.data.angle = 0.2
    sun.rotation_euler = (math.radians(40), math.radians(15), math.radians(30))
    bpy.context.scene.collection.objects.link(sun)
    world = bpy.data.worlds.new("world")
    world.use_nodes = True
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.5, 0.5, 0.5, 1)
    world.node_tree.nodes["Background"].inputs["Strength"].default_value = 0.6
    bpy.context.scene.world = world


def render(bpy, opts):
    scene = bpy.context.scene
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = opts["samples"]
    scene.cycles.use_denoising = False
    scene.cycles.max_bounces = 4
    scene.render.resolution_x, scene.render.resolution_y = opts["size"]
    scene.render.resolution_percentage = 100
    scene.render.film_transparent = False
    # Motion blur over half a frame: Cycles reads `velocity` in units per second and the shutter
    # in frames, so the frame rate must be the scene's.
    scene.render.use_motion_blur = opts["motion_blur"]
    scene.render.motion_blur_shutter = 0.5
    scene.render.fps = max(1, round(opts["fps"]))
    scene.render.fps_base = scene.render.fps / opts["fps"]
    out = os.path.abspath(opts["out"])
    ext = os.path.splitext(out)[1].lower()
    scene.render.image_settings.file_format = {".png": "PNG", ".bmp": "BMP"}.get(ext, "JPEG")
    if ext in (".jpg", ".jpeg"):
        scene.render.image_settings.quality = 85
    else:
        scene.render.image_settings.color_mode = "RGB"
    scene.view_settings.view_transform = "Standard"
    tmp = os.path.join(os.path.dirname(out), f".{os.path.basename(out)}.{os.getpid()}.tmp{ext}")
    scene.render.filepath = tmp
    bpy.ops.render.render(write_still=True)
    if not os.path.isfile(tmp):
        fail(f"Blender wrote no image for {opts['frame']}")
    os.replace(tmp, out)
    print(f"tools/render.py: wrote {opts['out']}")


def main():
    try:
        import bpy  # noqa: F401
    except ImportError:
        # Outside Blender: check the arguments here, then run this file inside Blender.
        opts = parse_args(sys.argv[1:])
        blender = os.environ.get("BLENDER", "blender")
        cmd = [blender, "-b", "--factory-startup", "-noaudio", "--python-exit-code", "1",
               "--python", os.path.abspath(__file__), "--", *sys.argv[1:]]
        try:
            proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True)
        except FileNotFoundError:
            fail(f"`{blender}` not found: install Blender (Debian: apt-get install blender) "
                 "or set BLENDER to its path")
        if proc.returncode != 0 or not os.path.isfile(opts["out"]):
            sys.stderr.write(proc.stdout[-4000:])
            fail(f"Blender failed on {opts['frame']} (exit {proc.returncode})")
        print(f"tools/render.py: wrote {opts['out']}")
        return
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    render_in_blender(parse_args(argv))


if __name__ == "__main__":
    main()
