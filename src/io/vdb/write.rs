//! Serialising grids to OpenVDB bytes: header, descriptors, metadata, transform, the 5-4-3
//! topology and the leaf buffers, with OpenVDB's inactive-value compression and zlib.

use super::{AnyGrid, GridClass, Meta, VdbGrid, VdbValue};
use crate::grid::Coord;
use crate::io::bytes::ByteWriter;
use flate2::write::ZlibEncoder;
use rayon::prelude::*;
use std::collections::BTreeMap;
use std::io::Write;

/// How leaf and node values are stored. Both keep OpenVDB's active-value masks (only active
/// values and the one or two distinct inactive ones are written). It is also `output.compression`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    /// zlib over the values (flate2), readable by every OpenVDB build.
    Zip,
    /// Raw values.
    None,
}

impl Compression {
    fn flags(self) -> u32 {
        match self {
            Compression::Zip => 0x1 | 0x2,
            Compression::None => 0x2,
        }
    }

    fn label(self) -> &'static str {
        match self {
            Compression::Zip => "zip + active values",
            Compression::None => "active values",
        }
    }
}

const FILE_VERSION: u32 = 224;
const N5_SLOTS: usize = 32768;
const N4_SLOTS: usize = 4096;

/// One file holding `grids`. `uuid_seed` makes the file's UUID (and so its bytes) reproducible.
pub fn encode_file(
    grids: &[AnyGrid],
    compression: Compression,
    half: bool,
    uuid_seed: u64,
) -> Vec<u8> {
    let parts: Vec<(&AnyGrid, Vec<EncodedLeaf>)> = grids
        .iter()
        .map(|g| (g, encode_leaves(g, compression, half)))
        .collect();
    encode_file_from_parts(&parts, compression, half, uuid_seed)
}

/// A leaf as the file stores it: its origin, its active mask and its buffer (the mask again and
/// the encoded, deflated values). Leaves can be encoded where their values are (each process of
/// a distributed run its own) and assembled into a file elsewhere.
#[derive(Clone, Debug, PartialEq)]
pub struct EncodedLeaf {
    /// Index coordinates of the leaf's voxel (0,0,0).
    pub origin: Coord,
    /// Active bits, 8 words of 64.
    pub active: [u64; 8],
    /// The leaf's buffer as written.
    pub buffer: Vec<u8>,
}

/// The leaves of `grid` encoded (in parallel), in the grid's order.
pub fn encode_leaves(grid: &AnyGrid, compression: Compression, half: bool) -> Vec<EncodedLeaf> {
    fn of<T: VdbValue>(g: &VdbGrid<T>, compression: Compression, half: bool) -> Vec<EncodedLeaf> {
        let enc = Encoder {
            zip: compression == Compression::Zip,
            half,
            bg: background(g, half),
        };
        g.leaves
            .par_iter()
            .map(|leaf| EncodedLeaf {
                origin: leaf.origin,
                active: leaf.active,
                buffer: leaf_buffer(leaf, &enc),
            })
            .collect()
    }
    match grid {
        AnyGrid::Float(g) => of(g, compression, half),
        AnyGrid::Vec3(g) => of(g, compression, half),
    }
}

/// One file holding grids whose leaves are encoded already: each grid's own `leaves` are ignored,
/// its leaves are the parts (any order; the file orders them by the tree). The same bytes as
/// [`encode_file`] for the same leaves.
pub fn encode_file_from_parts(
    grids: &[(&AnyGrid, Vec<EncodedLeaf>)],
    compression: Compression,
    half: bool,
    uuid_seed: u64,
) -> Vec<u8> {
    let mut out = Vec::new();
    out.put(0x5644_4220i64);
    out.put(FILE_VERSION);
    out.put(10u32);
    out.put(0u32);
    out.push(1); // has grid offsets
    out.extend_from_slice(uuid(uuid_seed).as_bytes());
    out.put(0u32); // no file metadata
    out.put(grids.len() as i32);
    for (g, leaves) in grids {
        match *g {
            AnyGrid::Float(g) => append_grid(&mut out, g, leaves, compression, half),
            AnyGrid::Vec3(g) => append_grid(&mut out, g, leaves, compression, half),
        }
    }
    out
}

fn background<T: VdbValue>(g: &VdbGrid<T>, half: bool) -> T {
    if half {
        g.background.rounded_to_half()
    } else {
        g.background
    }
}

/// A well-formed version-4-style UUID string from a seed (splitmix64).
fn uuid(seed: u64) -> String {
    let mut s = seed ^ 0x9E37_79B9_7F4A_7C15;
    let mut next = || {
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    };
    let (a, b) = (next(), next());
    let a = (a & !0xF000) | 0x4000; // version 4
    let b = (b & !(0xC << 60)) | (0x8 << 60); // variant 10xx
    format!(
        "{:08x}-{:04x}-{:04x}-{:04x}-{:012x}",
        a >> 32,
        (a >> 16) & 0xFFFF,
        a & 0xFFFF,
        b >> 48,
        b & 0xFFFF_FFFF_FFFF
    )
}

fn put_meta(out: &mut Vec<u8>, entries: &BTreeMap<String, Meta>) {
    out.put(entries.len() as u32);
    for (name, value) in entries {
        out.put_str(name);
        let (ty, bytes): (&str, Vec<u8>) = match value {
            Meta::Str(s) => ("string", s.as_bytes().to_vec()),
            Meta::Int(v) => ("int32", v.to_le_bytes().to_vec()),
            Meta::Long(v) => ("int64", v.to_le_bytes().to_vec()),
            Meta::Double(v) => ("double", v.to_le_bytes().to_vec()),
            Meta::Bool(v) => ("bool", vec![*v as u8]),
            Meta::Vec3i(v) => ("vec3i", v.iter().flat_map(|c| c.to_le_bytes()).collect()),
            Meta::Vec3d(v) => ("vec3d", v.iter().flat_map(|c| c.to_le_bytes()).collect()),
        };
        out.put_str(ty);
        out.put(bytes.len() as u32);
        out.extend_from_slice(&bytes);
    }
}

/// What sits in one N4 slot.
#[derive(Clone, Copy)]
enum Slot {
    Leaf(usize),
    Tile(usize),
}

type N4 = BTreeMap<usize, Slot>;
type N5 = BTreeMap<usize, N4>;

fn n5_index(c: Coord) -> usize {
    ((((c[0] & 4095) >> 7) << 10) | (((c[1] & 4095) >> 7) << 5) | ((c[2] & 4095) >> 7)) as usize
}

fn n4_index(c: Coord) -> usize {
    ((((c[0] & 127) >> 3) << 8) | (((c[1] & 127) >> 3) << 4) | ((c[2] & 127) >> 3)) as usize
}

fn root_key(c: Coord) -> Coord {
    [c[0] & !4095, c[1] & !4095, c[2] & !4095]
}

fn append_grid<T: VdbValue>(
    out: &mut Vec<u8>,
    g: &VdbGrid<T>,
    leaves: &[EncodedLeaf],
    compression: Compression,
    half: bool,
) {
    let tree = build_tree(g, leaves);
    let bg = background(g, half);
    let enc = Encoder {
        zip: compression == Compression::Zip,
        half,
        bg,
    };
    // Grid data up to the topology.
    let mut data = Vec::new();
    data.put(compression.flags());
    put_meta(&mut data, &grid_metadata(g, leaves, compression, half));
    put_transform(&mut data, g);
    data.put(1i32); // buffer count
    put_value(&mut data, &bg);
    data.put(0u32); // root tiles
    data.put(tree.len() as u32);
    let order = put_topology(&mut data, &tree, g, leaves, &enc);
    let topology_len = data.len();
    for &l in &order {
        data.extend_from_slice(&leaves[l].buffer);
    }
    // Descriptor with absolute offsets, then the data.
    let tree_name = if half {
        format!("{}_HalfFloat", T::TREE)
    } else {
        T::TREE.to_string()
    };
    out.put_str(&g.name);
    out.put_str(&tree_name);
    out.put_str("");
    let grid_pos = out.len() as i64 + 24;
    let block_pos = grid_pos + topology_len as i64;
    let end_pos = grid_pos + data.len() as i64;
    for p in [grid_pos, block_pos, end_pos] {
        out.put(p);
    }
    out.extend_from_slice(&data);
}

/// The tree: root children in ascending (x, y, z) order (OpenVDB hands buffers out in that
/// order), N4 children and leaves by increasing index.
fn build_tree<T: VdbValue>(g: &VdbGrid<T>, leaves: &[EncodedLeaf]) -> BTreeMap<Coord, N5> {
    let mut tree: BTreeMap<Coord, N5> = BTreeMap::new();
    for (i, l) in leaves.iter().enumerate() {
        let o = l.origin;
        tree.entry(root_key(o))
            .or_default()
            .entry(n5_index(o))
            .or_default()
            .insert(n4_index(o), Slot::Leaf(i));
    }
    for (i, &(o, _)) in g.tiles.iter().enumerate() {
        tree.entry(root_key(o))
            .or_default()
            .entry(n5_index(o))
            .or_default()
            .entry(n4_index(o))
            .or_insert(Slot::Tile(i));
    }
    tree
}

/// A `UniformScaleTranslateMap`: the translation, then scale, voxel size and the inverses
/// OpenVDB reads as stored; with a rotation, an `AffineMap`.
fn put_transform<T: VdbValue>(data: &mut Vec<u8>, g: &VdbGrid<T>) {
    if let Some(r) = g.rotation {
        return put_affine(data, g.voxel_size, g.translation, r);
    }
    data.put_str("UniformScaleTranslateMap");
    let h = g.voxel_size;
    for v in g
        .translation
        .iter()
        .chain(&[h; 3])
        .chain(&[h.abs(); 3])
        .chain(&[1.0 / h; 3])
        .chain(&[1.0 / (h * h); 3])
        .chain(&[0.5 / h; 3])
    {
        data.put(*v);
    }
}

/// An `AffineMap` taking index ijk to world R (h ijk + t): OpenVDB's 4×4 matrix acts on row
/// vectors (world = [ijk 1] M), stored row by row, so its upper 3×3 is h Rᵀ and its last row
/// R t.
fn put_affine(data: &mut Vec<u8>, h: f64, t: [f64; 3], r: [[f64; 3]; 3]) {
    data.put_str("AffineMap");
    let rt: [f64; 3] = std::array::from_fn(|i| (0..3).map(|j| r[i][j] * t[j]).sum());
    let upper: [[f64; 3]; 3] = std::array::from_fn(|i| std::array::from_fn(|j| h * r[j][i]));
    for row in upper {
        for v in row {
            data.put(v);
        }
        data.put(0.0f64);
    }
    for v in rt {
        data.put(v);
    }
    data.put(1.0f64);
}

/// The root's children, their internal nodes and the leaves' masks; returns the leaves in the
/// order their buffers must follow.
fn put_topology<T: VdbValue>(
    data: &mut Vec<u8>,
    tree: &BTreeMap<Coord, N5>,
    g: &VdbGrid<T>,
    leaves: &[EncodedLeaf],
    enc: &Encoder<T>,
) -> Vec<usize> {
    let (bg, half) = (enc.bg, enc.half);
    let mut order = Vec::with_capacity(leaves.len());
    for (origin, n5) in tree {
        for c in origin {
            data.put(*c);
        }
        let mut child = vec![0u64; N5_SLOTS / 64];
        for &i in n5.keys() {
            child[i >> 6] |= 1 << (i & 63);
        }
        put_mask(data, &child);
        put_mask(data, &vec![0u64; N5_SLOTS / 64]);
        let values: Vec<T> = (0..N5_SLOTS)
            .map(|i| if n5.contains_key(&i) { T::zero() } else { bg })
            .collect();
        enc.values(data, &values, &vec![0u64; N5_SLOTS / 64], Some(&child));
        for n4 in n5.values() {
            let mut child = vec![0u64; N4_SLOTS / 64];
            let mut values = vec![bg; N4_SLOTS];
            for (&i, slot) in n4 {
                match *slot {
                    Slot::Leaf(l) => {
                        child[i >> 6] |= 1 << (i & 63);
                        values[i] = T::zero();
                        order.push(l);
                    }
                    Slot::Tile(t) => {
                        values[i] = if half {
                            g.tiles[t].1.rounded_to_half()
                        } else {
                            g.tiles[t].1
                        };
                    }
                }
            }
            put_mask(data, &child);
            put_mask(data, &vec![0u64; N4_SLOTS / 64]);
            enc.values(data, &values, &vec![0u64; N4_SLOTS / 64], Some(&child));
            for (_, slot) in n4.iter().filter(|(_, s)| matches!(s, Slot::Leaf(_))) {
                if let Slot::Leaf(l) = *slot {
                    put_mask(data, &leaves[l].active);
                }
            }
        }
    }
    order
}

/// A leaf's buffer (mask again, then values), encoded and deflated.
fn leaf_buffer<T: VdbValue>(leaf: &super::Leaf<T>, enc: &Encoder<T>) -> Vec<u8> {
    let mut buf = Vec::with_capacity(64 + 512 * 4 * T::COMPONENTS);
    put_mask(&mut buf, &leaf.active);
    let values: Vec<T> = if enc.half {
        leaf.values.iter().map(|v| v.rounded_to_half()).collect()
    } else {
        leaf.values.to_vec()
    };
    enc.values(&mut buf, &values, &leaf.active, None);
    buf
}

fn grid_metadata<T: VdbValue>(
    g: &VdbGrid<T>,
    leaves: &[EncodedLeaf],
    compression: Compression,
    half: bool,
) -> BTreeMap<String, Meta> {
    let mut m: BTreeMap<String, Meta> = g.metadata.iter().cloned().collect();
    m.insert("name".into(), Meta::Str(g.name.clone()));
    let class = match g.class {
        GridClass::LevelSet => "level set",
        GridClass::FogVolume => "fog volume",
        GridClass::Unknown => "unknown",
    };
    m.insert("class".into(), Meta::Str(class.into()));
    if let Some(v) = g.vector_type {
        m.insert("vector_type".into(), Meta::Str(v.into()));
    }
    if half {
        m.insert("is_saved_as_half_float".into(), Meta::Bool(true));
    }
    m.insert(
        "file_compression".into(),
        Meta::Str(compression.label().into()),
    );
    // Statistics (vdb-rs's descriptor accessors expect them).
    let mut lo = [i32::MAX; 3];
    let mut hi = [i32::MIN; 3];
    let mut count = 0i64;
    for l in leaves {
        for (w, &word) in l.active.iter().enumerate() {
            let mut bits = word;
            while bits != 0 {
                let n = w * 64 + bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let c = [
                    l.origin[0] + (n >> 6) as i32,
                    l.origin[1] + ((n >> 3) & 7) as i32,
                    l.origin[2] + (n & 7) as i32,
                ];
                for a in 0..3 {
                    lo[a] = lo[a].min(c[a]);
                    hi[a] = hi[a].max(c[a]);
                }
                count += 1;
            }
        }
    }
    if count == 0 {
        lo = [0; 3];
        hi = [0; 3];
    }
    m.insert("file_bbox_min".into(), Meta::Vec3i(lo));
    m.insert("file_bbox_max".into(), Meta::Vec3i(hi));
    m.insert("file_voxel_count".into(), Meta::Long(count));
    let bytes = leaves.len() * (512 * 4 * T::COMPONENTS + 64 + 16);
    m.insert("file_mem_bytes".into(), Meta::Long(bytes as i64));
    m
}

fn put_mask(out: &mut Vec<u8>, words: &[u64]) {
    for w in words {
        out.put(*w);
    }
}

/// A value at full size (f32 components), as root backgrounds and inactive values are stored.
fn put_value<T: VdbValue>(out: &mut Vec<u8>, v: &T) {
    let c = v.components();
    for x in &c[..T::COMPONENTS] {
        out.put(*x);
    }
}

fn bit(mask: &[u64], i: usize) -> bool {
    mask[i >> 6] >> (i & 63) & 1 == 1
}

/// Writes "compressed values" (metadata byte, inactive values, selection mask, data chunk).
struct Encoder<T> {
    zip: bool,
    half: bool,
    /// The background, already rounded to half for half grids.
    bg: T,
}

impl<T: VdbValue> Encoder<T> {
    fn values(&self, out: &mut Vec<u8>, values: &[T], active: &[u64], child: Option<&[u64]>) {
        let n = values.len();
        let is_child = |i: usize| child.is_some_and(|c| bit(c, i));
        let eq = |a: &T, b: &T| a.bits() == b.bits();
        let (meta, val0, val1) = self.inactive_mode(values, active, child);
        out.push(meta);
        if let Some(v) = val0.filter(|_| matches!(meta, 2 | 4 | 5)) {
            put_value(out, &v);
        }
        if meta == 5 {
            put_value(out, &val1.unwrap());
        }
        if matches!(meta, 3..=5) {
            let sel_val = val1.unwrap();
            let mut sel = vec![0u64; n / 64];
            for (i, v) in values.iter().enumerate() {
                if !bit(active, i) && !is_child(i) && eq(v, &sel_val) {
                    sel[i >> 6] |= 1 << (i & 63);
                }
            }
            put_mask(out, &sel);
        }
        self.chunk(out, values, active, child, meta);
    }

    /// OpenVDB's metadata byte for the inactive values of a node (0–6: none or ±background,
    /// one or two other values, or mode 6, every value written), with the values it names.
    fn inactive_mode(
        &self,
        values: &[T],
        active: &[u64],
        child: Option<&[u64]>,
    ) -> (u8, Option<T>, Option<T>) {
        let neg_bg = self.bg.negated();
        let is_child = |i: usize| child.is_some_and(|c| bit(c, i));
        // Distinct inactive values, bit-exact, up to three.
        let mut distinct: Vec<T> = Vec::with_capacity(3);
        for (i, v) in values.iter().enumerate() {
            if bit(active, i) || is_child(i) {
                continue;
            }
            if !distinct.iter().any(|d| d.bits() == v.bits()) {
                distinct.push(*v);
                if distinct.len() == 3 {
                    break;
                }
            }
        }
        let eq = |a: &T, b: &T| a.bits() == b.bits();
        match distinct.as_slice() {
            [] => (0, None, None),
            [a] if eq(a, &self.bg) => (0, None, None),
            [a] if eq(a, &neg_bg) => (1, None, None),
            [a] => (2, Some(*a), None),
            [a, b] => {
                let (ab, bb) = (eq(a, &self.bg), eq(b, &self.bg));
                if !ab && !bb {
                    (5, Some(*a), Some(*b))
                } else {
                    let other = if ab { *b } else { *a };
                    if eq(&other, &neg_bg) {
                        (3, None, Some(self.bg))
                    } else {
                        (4, Some(other), Some(self.bg))
                    }
                }
            }
            _ => (6, None, None),
        }
    }

    /// The data chunk: the active values in index order (every value in mode 6, a child's as
    /// zero), half or full precision, zipped when that is smaller.
    fn chunk(
        &self,
        out: &mut Vec<u8>,
        values: &[T],
        active: &[u64],
        child: Option<&[u64]>,
        meta: u8,
    ) {
        let is_child = |i: usize| child.is_some_and(|c| bit(c, i));
        let mut raw = Vec::new();
        let mut count = 0usize;
        for (i, v) in values.iter().enumerate() {
            let take = if meta == 6 { true } else { bit(active, i) };
            if !take {
                continue;
            }
            let v = if meta == 6 && is_child(i) {
                T::zero()
            } else {
                *v
            };
            count += 1;
            for x in &v.components()[..T::COMPONENTS] {
                if self.half {
                    raw.put(half::f16::from_f32(*x));
                } else {
                    raw.put(*x);
                }
            }
        }
        if count == 0 {
            if self.zip && !self.half {
                out.put(0i64);
            }
            return;
        }
        if self.zip {
            let mut z = ZlibEncoder::new(Vec::new(), flate2::Compression::default());
            z.write_all(&raw).expect("writing to memory");
            let packed = z.finish().expect("writing to memory");
            if packed.len() < raw.len() {
                out.put(packed.len() as i64);
                out.extend_from_slice(&packed);
            } else {
                out.put(-(raw.len() as i64));
                out.extend_from_slice(&raw);
            }
        } else {
            out.extend_from_slice(&raw);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn uuids_are_well_formed_and_reproducible() {
        let u = uuid(7);
        assert_eq!(u.len(), 36);
        assert_eq!(u, uuid(7));
        assert_ne!(u, uuid(8));
        assert_eq!(&u[14..15], "4");
        assert!(u.chars().all(|c| c == '-' || c.is_ascii_hexdigit()));
    }
}
