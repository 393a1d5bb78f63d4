//! A file's grids split between processes: each one's *share* (the leaves it encoded and the
//! inactive tiles it holds) and the grids' *descriptions* (everything else a grid's header needs),
//! assembled into the one file [`super::encode_file`] would write for the same leaves.
//!
//! Both encodings are exnb's own (little-endian, length-prefixed); shares and descriptions read
//! back from part files are untrusted and every length is checked before it is used.

use super::write::{encode_file_from_parts, encode_leaves};
use super::{AnyGrid, Compression, EncodedLeaf, GridClass, Meta, VdbGrid, VdbValue};
use crate::io::bytes::{ByteReader, ByteWriter};
use crate::io::FormatError;

/// How the grids of a file are written, besides their leaves: what [`describe`] records.
#[derive(Clone, Debug)]
pub struct Described {
    /// The grids, without leaves or tiles.
    pub grids: Vec<AnyGrid>,
    /// Value compression.
    pub compression: Compression,
    /// Half-float values.
    pub half: bool,
    /// The seed of the file's UUID.
    pub uuid_seed: u64,
}

/// The vector types OpenVDB names (`vector_type` is a static string in [`VdbGrid`]).
const VECTOR_TYPES: [&str; 5] = [
    "invariant",
    "covariant",
    "covariant normalize",
    "contravariant relative",
    "contravariant absolute",
];

/// This process's share of `grids`: per grid, its leaves encoded (in parallel) and its tiles.
pub fn encode_share(grids: &[AnyGrid], compression: Compression, half: bool) -> Vec<u8> {
    let mut out = Vec::new();
    write_share(grids, compression, half, &mut out).expect("writing to memory");
    out
}

/// [`encode_share`] streamed to `w`, a grid's leaves at a time (the shares of several calls
/// follow one another as one call's over all their grids).
pub fn write_share(
    grids: &[AnyGrid],
    compression: Compression,
    half: bool,
    w: &mut dyn std::io::Write,
) -> std::io::Result<()> {
    let mut out = Vec::new();
    for g in grids {
        let leaves = encode_leaves(g, compression, half);
        out.put(leaves.len() as u64);
        for l in &leaves {
            for c in l.origin {
                out.put(c);
            }
            for word in l.active {
                out.put(word);
            }
            out.put(l.buffer.len() as u64);
            w.write_all(&out)?;
            w.write_all(&l.buffer)?;
            out.clear();
        }
        let tiles: &[([i32; 3], f32)] = match g {
            AnyGrid::Float(g) => &g.tiles,
            AnyGrid::Vec3(_) => &[],
        };
        out.put(tiles.len() as u64);
        for (c, v) in tiles {
            for x in c {
                out.put(*x);
            }
            out.put(*v);
        }
        w.write_all(&out)?;
        out.clear();
    }
    Ok(())
}

/// The file of the grids `d` describes, their leaves and tiles those of every share (any order
/// of shares gives the same bytes).
pub fn assemble(d: Described, shares: &[impl AsRef<[u8]>]) -> Result<Vec<u8>, FormatError> {
    let mut grids = d.grids;
    let mut leaves: Vec<Vec<EncodedLeaf>> = vec![Vec::new(); grids.len()];
    let mut seen: Vec<hashbrown::HashSet<[i32; 3]>> = vec![Default::default(); grids.len()];
    for share in shares {
        let mut r = ByteReader::new(share.as_ref());
        for ((g, into), seen) in grids.iter_mut().zip(&mut leaves).zip(&mut seen) {
            let n = r.u64("a share's leaf count")?;
            for _ in 0..n {
                let origin = [r.i32("a leaf")?, r.i32("a leaf")?, r.i32("a leaf")?];
                // A leaf's first voxel, well inside the index range, and one leaf per place.
                let placed = origin
                    .iter()
                    .all(|&c| c & 7 == 0 && c.unsigned_abs() < 1 << 30);
                if !placed || !seen.insert(origin) {
                    return Err(crate::io::corrupt!(
                        "a leaf at {origin:?} twice, or not on the 8-voxel grid"
                    ));
                }
                let mut active = [0u64; 8];
                for w in &mut active {
                    *w = r.u64("a leaf's mask")?;
                }
                let len = r.u64("a leaf's length")?;
                let len = usize::try_from(len).unwrap_or(usize::MAX);
                let buffer = r.take(len, "a leaf's buffer")?.to_vec();
                into.push(EncodedLeaf {
                    origin,
                    active,
                    buffer,
                });
            }
            let n = r.u64("a share's tile count")?;
            for _ in 0..n {
                let c = [r.i32("a tile")?, r.i32("a tile")?, r.i32("a tile")?];
                let v = r.f32("a tile's value")?;
                match g {
                    AnyGrid::Float(g) => g.tiles.push((c, v)),
                    AnyGrid::Vec3(_) => return Err(crate::io::corrupt!("a tile in a vector grid")),
                }
            }
        }
        if r.remaining() != 0 {
            return Err(crate::io::corrupt!("a share with trailing bytes"));
        }
    }
    let parts: Vec<(&AnyGrid, Vec<EncodedLeaf>)> = grids.iter().zip(leaves).collect();
    Ok(encode_file_from_parts(
        &parts,
        d.compression,
        d.half,
        d.uuid_seed,
    ))
}

/// `g` without its leaves and tiles.
pub fn bare(g: &AnyGrid) -> AnyGrid {
    described(std::slice::from_ref(g), Compression::None, false, 0)
        .grids
        .pop()
        .unwrap()
}

/// `grids` without their leaves and tiles, and how the file is written.
pub fn described(
    grids: &[AnyGrid],
    compression: Compression,
    half: bool,
    uuid_seed: u64,
) -> Described {
    fn bare<T: VdbValue>(g: &VdbGrid<T>) -> VdbGrid<T> {
        VdbGrid {
            name: g.name.clone(),
            class: g.class,
            background: g.background,
            leaves: Vec::new(),
            tiles: Vec::new(),
            voxel_size: g.voxel_size,
            translation: g.translation,
            rotation: g.rotation,
            metadata: g.metadata.clone(),
            vector_type: g.vector_type,
        }
    }
    Described {
        grids: grids
            .iter()
            .map(|g| match g {
                AnyGrid::Float(g) => AnyGrid::Float(bare(g)),
                AnyGrid::Vec3(g) => AnyGrid::Vec3(bare(g)),
            })
            .collect(),
        compression,
        half,
        uuid_seed,
    }
}

/// `d` as bytes (for a manifest).
pub fn encode_described(d: &Described) -> Vec<u8> {
    let mut out = Vec::new();
    out.push(match d.compression {
        Compression::Zip => 1,
        Compression::None => 0,
    });
    out.push(d.half as u8);
    out.put(d.uuid_seed);
    out.put(d.grids.len() as u32);
    for g in &d.grids {
        match g {
            AnyGrid::Float(g) => {
                out.push(0);
                put_grid(&mut out, g);
            }
            AnyGrid::Vec3(g) => {
                out.push(1);
                put_grid(&mut out, g);
            }
        }
    }
    out
}

fn put_grid<T: VdbValue>(out: &mut Vec<u8>, g: &VdbGrid<T>) {
    out.put_str(&g.name);
    out.push(match g.class {
        GridClass::LevelSet => 0,
        GridClass::FogVolume => 1,
        GridClass::Unknown => 2,
    });
    for c in &g.background.components()[..T::COMPONENTS] {
        out.put(*c);
    }
    out.put(g.voxel_size);
    for t in g.translation {
        out.put(t);
    }
    out.push(g.rotation.is_some() as u8);
    for row in g.rotation.iter().flatten() {
        for v in row {
            out.put(*v);
        }
    }
    out.put(g.metadata.len() as u32);
    for (k, m) in &g.metadata {
        out.put_str(k);
        match m {
            Meta::Str(s) => {
                out.push(0);
                out.put_str(s);
            }
            Meta::Int(v) => {
                out.push(1);
                out.put(*v);
            }
            Meta::Long(v) => {
                out.push(2);
                out.put(*v);
            }
            Meta::Double(v) => {
                out.push(3);
                out.put(*v);
            }
            Meta::Bool(v) => {
                out.push(4);
                out.push(*v as u8);
            }
            Meta::Vec3i(v) => {
                out.push(5);
                v.iter().for_each(|c| out.put(*c));
            }
            Meta::Vec3d(v) => {
                out.push(6);
                v.iter().for_each(|c| out.put(*c));
            }
        }
    }
    let vector = g
        .vector_type
        .and_then(|v| VECTOR_TYPES.iter().position(|&t| t == v));
    out.push(vector.map_or(u8::MAX, |i| i as u8));
}

/// What [`encode_described`] wrote.
pub fn decode_described(bytes: &[u8]) -> Result<Described, FormatError> {
    let mut r = ByteReader::new(bytes);
    let compression = match r.u8("the compression")? {
        1 => Compression::Zip,
        0 => Compression::None,
        _ => return Err(crate::io::corrupt!("a compression that is not 0 or 1")),
    };
    let half = r.u8("the half flag")? == 1;
    let uuid_seed = r.u64("the UUID seed")?;
    let n = r.count(1, "the grid count")?;
    let mut grids = Vec::with_capacity(n);
    for _ in 0..n {
        grids.push(match r.u8("a grid's type")? {
            0 => AnyGrid::Float(read_grid(&mut r, |c| c[0])?),
            1 => AnyGrid::Vec3(read_grid(&mut r, |c| c)?),
            _ => return Err(crate::io::corrupt!("a grid type that is not 0 or 1")),
        });
    }
    if r.remaining() != 0 {
        return Err(crate::io::corrupt!("grid descriptions with trailing bytes"));
    }
    Ok(Described {
        grids,
        compression,
        half,
        uuid_seed,
    })
}

fn read_grid<T: VdbValue>(
    r: &mut ByteReader,
    value: impl Fn([f32; 3]) -> T,
) -> Result<VdbGrid<T>, FormatError> {
    let name = r.string("a grid's name")?;
    let class = match r.u8("a grid's class")? {
        0 => GridClass::LevelSet,
        1 => GridClass::FogVolume,
        _ => GridClass::Unknown,
    };
    let mut bg = [0.0f32; 3];
    for c in bg.iter_mut().take(T::COMPONENTS) {
        *c = r.f32("the background")?;
    }
    let voxel_size = r.f64("the voxel size")?;
    let translation = [r.f64("")?, r.f64("")?, r.f64("the translation")?];
    let rotation = match r.u8("the rotation flag")? {
        0 => None,
        _ => {
            let mut m = [[0.0; 3]; 3];
            for v in m.iter_mut().flatten() {
                *v = r.f64("the rotation")?;
            }
            Some(m)
        }
    };
    let n = r.count(6, "the metadata count")?;
    let mut metadata = Vec::with_capacity(n);
    for _ in 0..n {
        let key = r.string("a metadata name")?;
        let m = match r.u8("a metadata type")? {
            0 => Meta::Str(r.string("a metadata string")?),
            1 => Meta::Int(r.i32("a metadata value")?),
            2 => Meta::Long(r.i64("a metadata value")?),
            3 => Meta::Double(r.f64("a metadata value")?),
            4 => Meta::Bool(r.u8("a metadata value")? != 0),
            5 => Meta::Vec3i([r.i32("")?, r.i32("")?, r.i32("a metadata value")?]),
            6 => Meta::Vec3d([r.f64("")?, r.f64("")?, r.f64("a metadata value")?]),
            _ => return Err(crate::io::corrupt!("a metadata type past 6")),
        };
        metadata.push((key, m));
    }
    let vector_type = VECTOR_TYPES.get(r.u8("the vector type")? as usize).copied();
    Ok(VdbGrid {
        name,
        class,
        background: value(bg),
        leaves: Vec::new(),
        tiles: Vec::new(),
        voxel_size,
        translation,
        rotation,
        metadata,
        vector_type,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::vdb::Leaf;

    fn grids(shift: i32) -> Vec<AnyGrid> {
        let mut f = VdbGrid {
            name: "surface".into(),
            class: GridClass::LevelSet,
            background: 0.3f32,
            leaves: Vec::new(),
            tiles: vec![([shift * 8, 16, 0], -0.3)],
            voxel_size: 0.1,
            translation: [0.05, 0.0, -1.0],
            rotation: Some([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]),
            metadata: vec![
                ("creator".into(), Meta::Str("exnb".into())),
                ("frame".into(), Meta::Int(3)),
                ("t".into(), Meta::Double(0.125)),
                ("b".into(), Meta::Bool(true)),
                ("v".into(), Meta::Vec3d([1.0, 2.0, 3.0])),
                ("i".into(), Meta::Vec3i([1, -2, 3])),
                ("l".into(), Meta::Long(-9)),
            ],
            vector_type: None,
        };
        let mut v = VdbGrid {
            name: "v".into(),
            class: GridClass::Unknown,
            background: [0.0f32; 3],
            leaves: Vec::new(),
            tiles: Vec::new(),
            voxel_size: 0.1,
            translation: [0.0; 3],
            rotation: None,
            metadata: Vec::new(),
            vector_type: Some("contravariant relative"),
        };
        for k in 0..3 {
            let o = [shift * 8, 8 * k, 0];
            let mut l = Leaf::new(o, 0.3f32);
            let mut lv = Leaf::new(o, [0.0f32; 3]);
            for n in (k as usize..512).step_by(7) {
                l.set_active(n, n as f32 * 0.01 - 0.2);
                lv.set_active(n, [n as f32, -1.0, 0.5]);
            }
            f.leaves.push(l);
            v.leaves.push(lv);
        }
        vec![AnyGrid::Float(f), AnyGrid::Vec3(v)]
    }

    /// Two processes' shares assembled through the described headers give the bytes of one file
    /// written from all the leaves; a truncated share is an error, not a panic.
    #[test]
    fn shares_assemble_to_the_whole_file() {
        let (a, b) = (grids(0), grids(1));
        let mut whole = a.clone();
        for (w, g) in whole.iter_mut().zip(&b) {
            match (w, g) {
                (AnyGrid::Float(w), AnyGrid::Float(g)) => {
                    w.leaves.extend(g.leaves.iter().cloned());
                    w.tiles.extend(g.tiles.iter().cloned());
                }
                (AnyGrid::Vec3(w), AnyGrid::Vec3(g)) => w.leaves.extend(g.leaves.iter().cloned()),
                _ => unreachable!(),
            }
        }
        for (compression, half) in [(Compression::Zip, false), (Compression::None, true)] {
            let expect = super::super::encode_file(&whole, compression, half, 42);
            let d = described(&a, compression, half, 42);
            let d = decode_described(&encode_described(&d)).unwrap();
            let shares = [
                encode_share(&b, compression, half),
                encode_share(&a, compression, half),
            ];
            assert_eq!(assemble(d.clone(), &shares).unwrap(), expect);
            let cut = [shares[0][..shares[0].len() - 3].to_vec()];
            assert!(assemble(d, &cut).is_err());
        }
    }
}
