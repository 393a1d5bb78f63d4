//! OpenVDB files (format 224, tree 5-4-3), written by exnb's own writer.
//!
//! A [`VdbGrid`] is a list of 8³ leaves, a background and the metadata OpenVDB readers use. It
//! knows nothing of the simulation: `output` builds grids from the fields, this module turns them
//! into bytes (format 224: the header, one descriptor per grid, topology then leaf buffers).

mod blosc;
mod read;
mod share;
mod write;

pub use read::{list_grids, read_float, FloatGrid, GridInfo};
pub use share::{
    assemble, bare, decode_described, described, encode_described, encode_share, write_share,
    Described,
};
pub use write::{encode_file, encode_file_from_parts, encode_leaves, Compression, EncodedLeaf};

use crate::grid::Coord;

/// A value type OpenVDB stores: `float` or `vec3s`.
pub trait VdbValue: Copy + Send + Sync + 'static {
    /// The tree's type name, e.g. `Tree_float_5_4_3`.
    const TREE: &'static str;
    /// Number of f32 components.
    const COMPONENTS: usize;
    /// The components.
    fn components(&self) -> [f32; 3];
    /// A bit-exact identity, for counting distinct inactive values.
    fn bits(&self) -> [u32; 3] {
        let c = self.components();
        [c[0].to_bits(), c[1].to_bits(), c[2].to_bits()]
    }
    /// The value with every component rounded to half precision.
    fn rounded_to_half(&self) -> Self;
    /// Zero (what internal nodes store in their child slots).
    fn zero() -> Self;
    /// The value with every component negated (−background, a level set's inside).
    fn negated(&self) -> Self;
}

impl VdbValue for f32 {
    const TREE: &'static str = "Tree_float_5_4_3";
    const COMPONENTS: usize = 1;
    fn components(&self) -> [f32; 3] {
        [*self, 0.0, 0.0]
    }
    fn rounded_to_half(&self) -> Self {
        half::f16::from_f32(*self).to_f32()
    }
    fn zero() -> Self {
        0.0
    }
    fn negated(&self) -> Self {
        -*self
    }
}

impl VdbValue for [f32; 3] {
    const TREE: &'static str = "Tree_vec3s_5_4_3";
    const COMPONENTS: usize = 3;
    fn components(&self) -> [f32; 3] {
        *self
    }
    fn rounded_to_half(&self) -> Self {
        self.map(|v| half::f16::from_f32(v).to_f32())
    }
    fn zero() -> Self {
        [0.0; 3]
    }
    fn negated(&self) -> Self {
        self.map(|v| -v)
    }
}

/// One 8³ leaf: its first voxel, the 512 values (x-major, z fastest) and the active bits.
#[derive(Clone, Debug)]
pub struct Leaf<T> {
    /// Index coordinates of voxel (0,0,0) of the leaf (multiples of 8).
    pub origin: Coord,
    /// The values, active and inactive.
    pub values: Box<[T; 512]>,
    /// Active bits, 8 words of 64 (bit n = voxel n).
    pub active: [u64; 8],
}

impl<T: Copy> Leaf<T> {
    /// A leaf of inactive `fill` values.
    pub fn new(origin: Coord, fill: T) -> Self {
        Leaf {
            origin,
            values: Box::new([fill; 512]),
            active: [0; 8],
        }
    }

    /// Sets voxel `n` to `v` and marks it active.
    pub fn set_active(&mut self, n: usize, v: T) {
        self.values[n] = v;
        self.active[n >> 6] |= 1 << (n & 63);
    }

    /// Whether any voxel is active.
    pub fn any_active(&self) -> bool {
        self.active.iter().any(|&w| w != 0)
    }
}

/// What a grid is, for readers (OpenVDB's `class` metadata).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GridClass {
    /// A signed distance field, negative inside.
    LevelSet,
    /// A density in [0, 1].
    FogVolume,
    /// Anything else.
    Unknown,
}

/// A metadata value of the types exnb writes.
#[derive(Clone, Debug, PartialEq)]
pub enum Meta {
    /// `string`.
    Str(String),
    /// `int32`.
    Int(i32),
    /// `int64`.
    Long(i64),
    /// `double`.
    Double(f64),
    /// `bool`.
    Bool(bool),
    /// `vec3i`.
    Vec3i([i32; 3]),
    /// `vec3d`.
    Vec3d([f64; 3]),
}

/// A grid ready to be written.
#[derive(Clone, Debug)]
pub struct VdbGrid<T> {
    /// Grid name (also the `name` metadata).
    pub name: String,
    /// Grid class.
    pub class: GridClass,
    /// Value outside every leaf and tile.
    pub background: T,
    /// Leaves, any order (the writer sorts them).
    pub leaves: Vec<Leaf<T>>,
    /// Inactive 8³ tiles and their value (level-set interiors: −background).
    pub tiles: Vec<(Coord, T)>,
    /// Voxel size in world units.
    pub voxel_size: f64,
    /// World position of voxel (0,0,0)'s centre.
    pub translation: [f64; 3],
    /// A rotation applied after the scale and translation (rows: world axes), written as an
    /// `AffineMap`; `None` writes the `UniformScaleTranslateMap` every reader knows.
    pub rotation: Option<[[f64; 3]; 3]>,
    /// Extra metadata (creator, frame, time, …); `name`, `class` and the file statistics are added.
    pub metadata: Vec<(String, Meta)>,
    /// `vector_type` for vec3 grids (e.g. `contravariant relative`).
    pub vector_type: Option<&'static str>,
}

/// Any grid a file may hold.
#[derive(Clone, Debug)]
pub enum AnyGrid {
    /// A float grid.
    Float(VdbGrid<f32>),
    /// A vec3s grid.
    Vec3(VdbGrid<[f32; 3]>),
}

impl AnyGrid {
    /// The grid's name.
    pub fn name(&self) -> &str {
        match self {
            AnyGrid::Float(g) => &g.name,
            AnyGrid::Vec3(g) => &g.name,
        }
    }

    /// Number of active voxels.
    pub fn active_voxels(&self) -> u64 {
        let count = |l: &[u64; 8]| l.iter().map(|w| w.count_ones() as u64).sum::<u64>();
        match self {
            AnyGrid::Float(g) => g.leaves.iter().map(|l| count(&l.active)).sum(),
            AnyGrid::Vec3(g) => g.leaves.iter().map(|l| count(&l.active)).sum(),
        }
    }
}
