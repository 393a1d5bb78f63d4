//! Reading float grids from OpenVDB files (format 222–225, tree 5-4-3) with exnb's own parser, as
//! initial liquid or obstacles.
//!
//! Every length and count is checked against the bytes that are left before it sizes anything,
//! decompressed chunks must inflate to exactly the node's size, and the voxels a grid may expand
//! to are capped by the file's size, so no file makes exnb allocate more than a small multiple of
//! what it holds. Full and half precision; no compression, zip, or blosc with LZ4 or zlib inside
//! (what OpenVDB writes); active-mask compression with every inactive-value mode.

use super::blosc;
use crate::io::bytes::{printable, ByteReader};
use crate::io::{corrupt, unsupported, FormatError};

const MAGIC: i64 = 0x5644_4220;
const ZIP: u32 = 0x1;
const ACTIVE_MASK: u32 = 0x2;
const BLOSC: u32 = 0x4;
/// Voxels a grid may hold per byte of its file. A leaf costs at least 137 bytes for its 512
/// voxels (two masks, a header and one byte of data), so a real file stays below 4; a file whose
/// active tiles would expand to more is refused.
const VOXELS_PER_FILE_BYTE: usize = 4;
/// Voxel sizes a scene can use, in scene units (metres).
const VOXEL_SIZE_RANGE: (f64, f64) = (1e-6, 1e4);

/// A grid as its file describes it.
#[derive(Clone, Debug, PartialEq)]
pub struct GridInfo {
    /// The grid's name.
    pub name: String,
    /// Its tree type, e.g. `Tree_float_5_4_3` or `Tree_vec3s_5_4_3_HalfFloat`.
    pub tree: String,
    grid_pos: usize,
    block_pos: usize,
    end_pos: usize,
}

impl GridInfo {
    /// Whether the grid holds single floats (full or half precision).
    pub fn is_float(&self) -> bool {
        self.tree == "Tree_float_5_4_3" || self.tree == "Tree_float_5_4_3_HalfFloat"
    }
}

/// A float grid's active voxels and its transform.
#[derive(Clone, Debug, PartialEq)]
pub struct FloatGrid {
    /// The grid's name.
    pub name: String,
    /// The `class` metadata, if any (`level set`, `fog volume`, …).
    pub class: Option<String>,
    /// Voxel edge in world units.
    pub voxel_size: f64,
    /// World position of voxel (0,0,0)'s centre.
    pub translation: [f64; 3],
    /// The value of inactive space outside.
    pub background: f32,
    /// Whether values were stored as half floats.
    pub half: bool,
    /// Active voxels (index coordinates, value), leaves in file order; active 8³ tiles expanded.
    pub voxels: Vec<([i32; 3], f32)>,
}

/// The grids of an OpenVDB file, after checking its header and every descriptor's offsets.
pub fn list_grids(data: &[u8]) -> Result<Vec<GridInfo>, FormatError> {
    let mut b = ByteReader::new(data);
    if b.i64("the magic number")? != MAGIC {
        return Err(FormatError::NotThisFormat(
            "an OpenVDB file (wrong magic number)",
        ));
    }
    let version = b.u32("the file version")?;
    if !(222..=225).contains(&version) {
        return Err(unsupported!(
            "file format version {version} is not supported (222 to 225 are: OpenVDB 3 and later)"
        ));
    }
    b.take(8, "the library version")?;
    if b.u8("the offsets flag")? != 1 {
        return Err(unsupported!(
            "the file has no grid offsets (written as a stream, not a file)"
        ));
    }
    b.take(36, "the UUID")?;
    skip_metadata(&mut b)?;
    let count = b.count(36, "the grid count")?;
    let mut grids: Vec<GridInfo> = Vec::with_capacity(count);
    for g in 0..count {
        let name = b.string("a grid name")?;
        let tree = b.string("a grid type")?;
        let parent = b.string("an instance parent")?;
        let pos = |b: &mut ByteReader, what| b.i64(what).map(|v| usize::try_from(v).ok());
        let grid_pos = pos(&mut b, "grid_pos")?;
        let block_pos = pos(&mut b, "block_pos")?;
        let end_pos = pos(&mut b, "end_pos")?;
        let offsets = match (grid_pos, block_pos, end_pos) {
            (Some(g), Some(bl), Some(e))
                if g == b.position() && g <= bl && bl <= e && e <= data.len() =>
            {
                (g, bl, e)
            }
            _ => {
                return Err(corrupt!(
                "grid {g} (`{}`) has offsets outside the file's {} bytes (truncated or corrupt)",
                printable(&name),
                data.len()
            ))
            }
        };
        if !parent.is_empty() {
            return Err(unsupported!(
                "grid `{}` is an instance of `{}`, which exnb does not read",
                printable(&name),
                printable(&parent)
            ));
        }
        if grids.iter().any(|i| i.name == name) {
            return Err(corrupt!("two grids are named `{}`", printable(&name)));
        }
        grids.push(GridInfo {
            name,
            tree,
            grid_pos: offsets.0,
            block_pos: offsets.1,
            end_pos: offsets.2,
        });
        b.seek(offsets.2, "the next grid descriptor")?;
    }
    Ok(grids)
}

fn skip_metadata(b: &mut ByteReader) -> Result<(), FormatError> {
    for _ in 0..b.count(12, "the metadata count")? {
        b.string("a metadata name")?;
        b.string("a metadata type")?;
        let n = b.count(1, "a metadata size")?;
        b.take(n, "a metadata value")?;
    }
    Ok(())
}

/// The grid metadata exnb uses.
struct GridMeta {
    class: Option<String>,
    half: Option<bool>,
}

fn read_metadata(b: &mut ByteReader) -> Result<GridMeta, FormatError> {
    let mut m = GridMeta {
        class: None,
        half: None,
    };
    for _ in 0..b.count(12, "the grid metadata count")? {
        let name = b.string("a metadata name")?;
        let ty = b.string("a metadata type")?;
        let n = b.count(1, "a metadata size")?;
        let value = b.take(n, "a metadata value")?;
        match (name.as_str(), ty.as_str()) {
            ("class", "string") => m.class = Some(String::from_utf8_lossy(value).into_owned()),
            ("is_saved_as_half_float", "bool") if n == 1 => m.half = Some(value[0] != 0),
            _ => {}
        }
    }
    Ok(m)
}

/// Reads the transform: the voxel size and the world position of voxel (0,0,0).
fn read_transform(b: &mut ByteReader) -> Result<(f64, [f64; 3]), FormatError> {
    let map = b.string("the transform's map type")?;
    let mut f = |n: usize| -> Result<Vec<f64>, FormatError> {
        (0..n).map(|_| b.f64("the transform")).collect()
    };
    let (scale, translation) = match map.as_str() {
        "UniformScaleMap" | "ScaleMap" => {
            let v = f(15)?;
            ([v[0], v[1], v[2]], [0.0; 3])
        }
        "UniformScaleTranslateMap" | "ScaleTranslateMap" => {
            let v = f(18)?;
            ([v[3], v[4], v[5]], [v[0], v[1], v[2]])
        }
        "TranslationMap" => {
            let v = f(3)?;
            ([1.0; 3], [v[0], v[1], v[2]])
        }
        "AffineMap" => {
            let m = f(16)?;
            let off_diagonal = [1, 2, 3, 4, 6, 7, 8, 9, 11];
            if off_diagonal.iter().any(|&i| m[i] != 0.0) || m[15] != 1.0 {
                return Err(unsupported!("the grid's transform rotates or shears; exnb reads scaled and translated grids only"));
            }
            ([m[0], m[5], m[10]], [m[12], m[13], m[14]])
        }
        other => {
            return Err(unsupported!(
                "the grid's transform `{}` is not supported (scale and translation maps are)",
                printable(other)
            ))
        }
    };
    let s = scale[0];
    if scale.iter().any(|&v| v < 0.0) {
        return Err(corrupt!(
            "the grid's transform mirrors space (voxel size {scale:?}); a level set needs positive voxel sizes"
        ));
    }
    if !scale.iter().all(|v| v.is_finite()) || !translation.iter().all(|v| v.is_finite()) {
        return Err(corrupt!(
            "the grid's transform is not finite (voxel size {scale:?}, translation {translation:?})"
        ));
    }
    if !(VOXEL_SIZE_RANGE.0..=VOXEL_SIZE_RANGE.1).contains(&s) {
        return Err(corrupt!(
            "the grid's voxel size {s} is outside {} to {} (scene units, metres)",
            VOXEL_SIZE_RANGE.0,
            VOXEL_SIZE_RANGE.1
        ));
    }
    if (scale[1] - s).abs() > 1e-9 * s || (scale[2] - s).abs() > 1e-9 * s {
        return Err(corrupt!(
            "the grid has non-uniform voxels {scale:?}; a level set needs cubes"
        ));
    }
    Ok((s, translation))
}

/// How a grid's node values are stored.
#[derive(Clone, Copy)]
struct Codec {
    compression: u32,
    half: bool,
}

/// Set bits of a mask, in increasing order.
fn ones(mask: &[u64]) -> impl Iterator<Item = usize> + '_ {
    mask.iter().enumerate().flat_map(|(w, &bits)| {
        (0..64)
            .filter(move |i| bits >> i & 1 == 1)
            .map(move |i| w * 64 + i)
    })
}

fn read_mask(b: &mut ByteReader, bits: usize, what: &str) -> Result<Vec<u64>, FormatError> {
    Ok(b.take(bits / 8, what)?
        .chunks_exact(8)
        .map(|c| u64::from_le_bytes(c.try_into().expect("8 bytes")))
        .collect())
}

fn popcount(mask: &[u64]) -> usize {
    mask.iter().map(|w| w.count_ones() as usize).sum()
}

impl Codec {
    /// Reads one node's "compressed values" (`n` of them, `mask` the node's active bits) and
    /// returns the active values in index order when `want`, or skips them.
    fn values(
        &self,
        b: &mut ByteReader,
        n: usize,
        mask: &[u64],
        want: bool,
    ) -> Result<Vec<f32>, FormatError> {
        let meta = b.u8("a node's compression byte")?;
        if meta > 6 {
            return Err(corrupt!(
                "a node's compression byte is {meta} at byte {} (0 to 6 are valid)",
                b.position() - 1
            ));
        }
        if matches!(meta, 2 | 4 | 5) {
            b.f32("an inactive value")?;
        }
        if meta == 5 {
            b.f32("an inactive value")?;
        }
        if matches!(meta, 3..=5) {
            b.take(n / 8, "a selection mask")?;
        }
        let active = popcount(mask);
        let stored = if self.compression & ACTIVE_MASK != 0 && meta != 6 {
            active
        } else {
            n
        };
        let size = if self.half { 2 } else { 4 };
        let bytes = stored * size;
        let raw = self.chunk(b, bytes, want)?;
        if !want {
            return Ok(Vec::new());
        }
        let value = |i: usize| -> f32 {
            let c = &raw[i * size..(i + 1) * size];
            if self.half {
                half::f16::from_le_bytes([c[0], c[1]]).to_f32()
            } else {
                f32::from_le_bytes([c[0], c[1], c[2], c[3]])
            }
        };
        Ok(if stored == active {
            (0..active).map(value).collect()
        } else {
            ones(mask).map(value).collect()
        })
    }

    /// The data chunk of `bytes` bytes (empty when not `want`, after checking its framing).
    fn chunk(&self, b: &mut ByteReader, bytes: usize, want: bool) -> Result<Vec<u8>, FormatError> {
        let packed = self.compression & (ZIP | BLOSC) != 0;
        if !packed {
            let raw = b.take(bytes, "node values")?;
            return Ok(if want { raw.to_vec() } else { Vec::new() });
        }
        if self.half && bytes == 0 {
            return Ok(Vec::new());
        }
        let at = b.position();
        let n = b.i64("a compressed chunk's size")?;
        if n <= 0 {
            let len = n
                .checked_neg()
                .and_then(|v| usize::try_from(v).ok())
                .filter(|&v| v == bytes)
                .ok_or_else(|| {
                    corrupt!("an uncompressed chunk at byte {at} holds {n} bytes where {bytes} are expected")
                })?;
            let raw = b.take(len, "node values")?;
            return Ok(if want { raw.to_vec() } else { Vec::new() });
        }
        let len = usize::try_from(n).map_err(|_| corrupt!("a chunk size overflows"))?;
        let data = b.take(len, "a compressed chunk")?;
        if !want {
            return Ok(Vec::new());
        }
        if self.compression & BLOSC != 0 {
            blosc::decompress(data, bytes).map_err(|e| e.within(format!("the chunk at byte {at}")))
        } else {
            inflate(data, bytes).map_err(|e| e.within(format!("the chunk at byte {at}")))
        }
    }
}

/// Inflates a zlib stream that must give exactly `bytes` bytes.
fn inflate(data: &[u8], bytes: usize) -> Result<Vec<u8>, FormatError> {
    let mut out = vec![0u8; bytes];
    let mut z = flate2::Decompress::new(true);
    let status = z
        .decompress(data, &mut out, flate2::FlushDecompress::Finish)
        .map_err(|e| corrupt!("a zip chunk is corrupt ({e})"))?;
    if z.total_out() as usize != bytes || status != flate2::Status::StreamEnd {
        return Err(corrupt!(
            "a zip chunk inflates to {}{} bytes where {bytes} are expected",
            z.total_out(),
            if status == flate2::Status::StreamEnd {
                ""
            } else {
                " or more"
            }
        ));
    }
    Ok(out)
}

/// Reads float grid `info` of the file `data`.
pub fn read_float_grid(data: &[u8], info: &GridInfo) -> Result<FloatGrid, FormatError> {
    if !info.is_float() {
        return Err(corrupt!(
            "grid `{}` holds {}, not floats",
            printable(&info.name),
            printable(&info.tree)
        ));
    }
    let body = &data[..info.end_pos];
    let mut b = ByteReader::new(body);
    b.seek(info.grid_pos, "the grid")?;
    let compression = b.u32("the grid's compression")?;
    if compression & !(ZIP | ACTIVE_MASK | BLOSC) != 0 {
        return Err(corrupt!(
            "the grid's compression flags {compression:#x} are not OpenVDB's"
        ));
    }
    let meta = read_metadata(&mut b)?;
    let (voxel_size, translation) = read_transform(&mut b)?;
    let codec = Codec {
        compression,
        half: meta
            .half
            .unwrap_or_else(|| info.tree.ends_with("_HalfFloat")),
    };
    if b.i32("the buffer count")? != 1 {
        return Err(corrupt!("the grid's buffer count is not 1"));
    }
    let background = b.f32("the background")?;
    if !background.is_finite() {
        return Err(corrupt!("the grid's background {background} is not finite"));
    }
    let (leaves, tiles, voxels) = read_topology(&mut b, codec, VOXELS_PER_FILE_BYTE * data.len())?;
    if b.position() != info.block_pos {
        return Err(corrupt!(
            "the grid's topology ends at byte {} but its leaf data starts at {} (corrupt)",
            b.position(),
            info.block_pos
        ));
    }
    let mut out = Vec::with_capacity(voxels);
    for (o, mask) in &leaves {
        if read_mask(&mut b, 512, "a leaf's value mask")? != *mask {
            return Err(corrupt!(
                "leaf {o:?}'s two copies of its value mask differ (corrupt)"
            ));
        }
        let values = codec.values(&mut b, 512, mask, true)?;
        out.extend(ones(mask).zip(values).map(|(n, v)| {
            let n = n as i32;
            ([o[0] + (n >> 6), o[1] + ((n >> 3) & 7), o[2] + (n & 7)], v)
        }));
    }
    for (o, v) in tiles {
        out.extend((0..512).map(|n| ([o[0] + (n >> 6), o[1] + ((n >> 3) & 7), o[2] + (n & 7)], v)));
    }
    Ok(FloatGrid {
        name: info.name.clone(),
        class: meta.class,
        voxel_size,
        translation,
        background,
        half: codec.half,
        voxels: out,
    })
}

/// Leaves and active 8³ tiles found in a tree's topology.
type Topology = (Vec<([i32; 3], Vec<u64>)>, Vec<([i32; 3], f32)>, usize);

/// Reads a tree's topology: its leaves (origin, active bits) and active 8³ tiles (origin, value),
/// and the voxels they hold, refused past `budget`.
fn read_topology(b: &mut ByteReader, codec: Codec, budget: usize) -> Result<Topology, FormatError> {
    let root_tiles = b.count(17, "the root tile count")?;
    let root_children = b.count(12 + 8192, "the root child count")?;
    for _ in 0..root_tiles {
        b.take(16, "a root tile")?;
        if b.u8("a root tile's active flag")? != 0 {
            return Err(corrupt!(
                "the grid has active 4096³ tiles: not a narrow-band level set"
            ));
        }
    }
    let mut leaves: Vec<([i32; 3], Vec<u64>)> = Vec::new();
    let mut tiles: Vec<([i32; 3], f32)> = Vec::new();
    let mut voxels = 0usize;
    for _ in 0..root_children {
        let origin = [
            b.i32("a root child")?,
            b.i32("a root child")?,
            b.i32("a root child")?,
        ];
        if origin.iter().any(|c| c & 4095 != 0) {
            return Err(corrupt!(
                "a root child's origin {origin:?} is not a multiple of 4096 (corrupt)"
            ));
        }
        let children = read_mask(b, 32768, "a 4096³ node's child mask")?;
        let active = read_mask(b, 32768, "a 4096³ node's value mask")?;
        if popcount(&active) > 0 {
            return Err(corrupt!(
                "the grid has active 128³ tiles: not a narrow-band level set"
            ));
        }
        codec.values(b, 32768, &active, false)?;
        for i in ones(&children) {
            let o4 = child_origin(origin, i, 5, 7);
            let children4 = read_mask(b, 4096, "a 128³ node's child mask")?;
            let active4 = read_mask(b, 4096, "a 128³ node's value mask")?;
            if children4.iter().zip(&active4).any(|(c, a)| c & a != 0) {
                return Err(corrupt!(
                    "a 128³ node marks a slot both child and tile (corrupt)"
                ));
            }
            let values = codec.values(b, 4096, &active4, true)?;
            for (t, v) in ones(&active4).zip(values) {
                tiles.push((child_origin(o4, t, 4, 3), v));
                voxels += 512;
            }
            for l in ones(&children4) {
                let mask = read_mask(b, 512, "a leaf's value mask")?;
                voxels += popcount(&mask);
                leaves.push((child_origin(o4, l, 4, 3), mask));
            }
            if voxels > budget {
                return Err(corrupt!(
                    "the grid would expand to more than {budget} voxels, {VOXELS_PER_FILE_BYTE} per byte of the file (corrupt, or not a narrow band)"
                ));
            }
        }
    }
    Ok((leaves, tiles, voxels))
}

/// The origin of child `index` of a node at `origin` whose children are `1 << child_log2` wide
/// and indexed with `log2` bits per axis.
fn child_origin(origin: [i32; 3], index: usize, log2: u32, child_log2: u32) -> [i32; 3] {
    let i = index as i32;
    let m = (1 << log2) - 1;
    [
        origin[0] + (((i >> (2 * log2)) & m) << child_log2),
        origin[1] + (((i >> log2) & m) << child_log2),
        origin[2] + ((i & m) << child_log2),
    ]
}

/// Chooses the grid to read: `grid` by name, else the file's only float grid, else `surface`.
fn choose<'a>(grids: &'a [GridInfo], grid: Option<&str>) -> Result<&'a GridInfo, FormatError> {
    let floats: Vec<&GridInfo> = grids.iter().filter(|g| g.is_float()).collect();
    let names = || {
        grids
            .iter()
            .map(|g| format!("`{}` ({})", printable(&g.name), printable(&g.tree)))
            .collect::<Vec<_>>()
            .join(", ")
    };
    match grid {
        Some(g) => floats
            .into_iter()
            .find(|i| i.name == g)
            .ok_or_else(|| corrupt!("no float grid named `{g}`; the file has {}", names())),
        None if floats.len() == 1 => Ok(floats[0]),
        None => floats
            .into_iter()
            .find(|i| i.name == "surface")
            .ok_or_else(|| {
                if grids.is_empty() {
                    corrupt!("the file holds no grids")
                } else {
                    corrupt!(
                        "say which grid to use with `grid = \"…\"`; the file has {}",
                        names()
                    )
                }
            }),
    }
}

/// Reads the float grid `grid` of an OpenVDB file's bytes (or its only float grid, or `surface`).
pub fn read_float(data: &[u8], grid: Option<&str>) -> Result<FloatGrid, FormatError> {
    let grids = list_grids(data)?;
    let info = choose(&grids, grid)?;
    read_float_grid(data, info).map_err(|e| e.within(format!("grid `{}`", printable(&info.name))))
}
