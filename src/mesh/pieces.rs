//! Leaving out of a mesh the pieces too small for the grid to hold from frame to frame.
//!
//! A level set sampled once a cell keeps no drop much under a cell across: such a speck is a
//! node or two barely below zero, enclosing hundredths of a cell, and it comes and goes from
//! frame to frame as the drop moves between cell centres (on the obstacle course at 96, 72 of
//! 101 pieces in a frame enclosed under half a cell). A renderer shows that as pieces blinking in
//! and out; the particle files keep those drops.

use crate::vec3::{cross, dot};

/// The mesh without its closed pieces enclosing less than `min_volume` (cells³, either
/// orientation: a bubble's inverted piece counts by its size), vertices renumbered in order.
pub(super) fn drop_small_pieces(
    vertices: Vec<[f32; 3]>,
    triangles: Vec<[u32; 3]>,
    min_volume: f32,
) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
    if min_volume <= 0.0 || triangles.is_empty() {
        return (vertices, triangles);
    }
    let mut parent: Vec<u32> = (0..vertices.len() as u32).collect();
    fn root(parent: &mut [u32], mut i: u32) -> u32 {
        while parent[i as usize] != i {
            let up = parent[parent[i as usize] as usize];
            parent[i as usize] = up;
            i = up;
        }
        i
    }
    for t in &triangles {
        let a = root(&mut parent, t[0]);
        for &v in &t[1..] {
            let b = root(&mut parent, v);
            if a != b {
                parent[b as usize] = a;
            }
        }
    }
    // Enclosed volume per piece (divergence theorem, in triangle order).
    let mut volume = vec![0.0f64; vertices.len()];
    for t in &triangles {
        let [a, b, c] = t.map(|i| vertices[i as usize].map(f64::from));
        volume[root(&mut parent, t[0]) as usize] += dot(a, cross(b, c)) / 6.0;
    }
    let keep: Vec<bool> = (0..vertices.len() as u32)
        .map(|i| volume[root(&mut parent, i) as usize].abs() >= min_volume as f64)
        .collect();
    let mut index = vec![u32::MAX; vertices.len()];
    let mut kept = Vec::with_capacity(vertices.len());
    for (i, v) in vertices.into_iter().enumerate() {
        if keep[i] {
            index[i] = kept.len() as u32;
            kept.push(v);
        }
    }
    let triangles = triangles
        .into_iter()
        .filter(|t| keep[t[0] as usize])
        .map(|t| t.map(|i| index[i as usize]))
        .collect();
    (kept, triangles)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A closed tetrahedron's corners and its four outward faces, scaled by `s` and moved by `o`.
    fn tet(s: f32, o: f32, first: u32) -> (Vec<[f32; 3]>, Vec<[u32; 3]>) {
        let v = vec![[o, o, o], [o + s, o, o], [o, o + s, o], [o, o, o + s]];
        let f = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]];
        (v, f.iter().map(|t| t.map(|i: u32| i + first)).collect())
    }

    #[test]
    fn pieces_under_the_volume_go_and_the_rest_keep_their_order() {
        // A big tetrahedron (s = 3: 4.5 cells³), a speck (s = 0.5: 0.02), and an inverted big
        // one (a bubble's orientation): the speck goes, both big ones stay, renumbered.
        let (mut v, mut t) = tet(3.0, 0.0, 0);
        for (s, o) in [(0.5, 10.0), (3.0, 20.0)] {
            let (v2, t2) = tet(s, o, v.len() as u32);
            v.extend(v2);
            t.extend(t2);
        }
        let n = t.len();
        t[n - 4..].iter_mut().for_each(|f| f.swap(1, 2));
        let (kv, kt) = drop_small_pieces(v.clone(), t, 0.5);
        assert_eq!(kv.len(), 8);
        assert_eq!(kt.len(), 8);
        assert_eq!(kv[..4], v[..4]);
        assert_eq!(kv[4..], v[8..]);
        assert!(kt.iter().flatten().all(|&i| i < 8));
        assert!(kt[4..].iter().flatten().all(|&i| i >= 4));
    }
}
