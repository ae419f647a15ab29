//! assets/holder.stl, read as any mesh tool would read it (stl_io, vertices merged by
//! their exact coordinates), is one watertight, consistently oriented solid whose stem does
//! not reach into the sample space — checked here without robct's mesh code; and so is the
//! multi-grasp variant `robct holder --stl --grasps` writes, whose volume is that of the
//! holder and its two side stems (computed from their geometry).

use std::collections::HashMap;

mod common;
use common::{assert_success, robct};

const STL: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/holder.stl");

/// Triangles of assets/holder.stl as indices into vertices merged by exact f32 coordinates.
fn load() -> (Vec<[f32; 3]>, Vec<[usize; 3]>) {
    load_stl(std::path::Path::new(STL))
}

/// Triangles of an STL file as indices into vertices merged by exact f32 coordinates.
fn load_stl(path: &std::path::Path) -> (Vec<[f32; 3]>, Vec<[usize; 3]>) {
    let mut file = std::fs::File::open(path).unwrap();
    let mesh = stl_io::read_stl(&mut file).unwrap();
    let mut index: HashMap<[u32; 3], usize> = HashMap::new();
    let mut vertices = Vec::new();
    let mut triangles = Vec::new();
    for face in &mesh.faces {
        let t = face.vertices.map(|i| {
            let v = mesh.vertices[i];
            let key = [v[0].to_bits(), v[1].to_bits(), v[2].to_bits()];
            *index.entry(key).or_insert_with(|| {
                vertices.push([v[0], v[1], v[2]]);
                vertices.len() - 1
            })
        });
        triangles.push(t);
    }
    (vertices, triangles)
}

#[test]
fn holder_stl_is_one_watertight_outward_solid() {
    let (vertices, triangles) = load();
    let volume = solid_volume(&vertices, &triangles);
    assert!(
        volume > 45_000.0 && volume < 60_000.0,
        "volume {volume} mm³"
    );
}

/// The multi-grasp holder as printed: one solid, its volume the holder's plus two side
/// stems, each 15 mm high (w 16..31 mm), 20 mm wide, from the tube wall's outer surface (a
/// 120-gon of radius 20 mm, whose 20 facets between ±30° it covers) to 139 mm out.
#[test]
fn multi_grasp_holder_stl_is_one_watertight_solid_of_holder_and_side_stems() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("holder_grips.stl");
    let out = robct()
        .args(["holder", "--stl"])
        .arg(&path)
        .arg("--grasps")
        .output()
        .unwrap();
    assert_success(&out);
    let (vertices, triangles) = load_stl(&path);
    let volume = solid_volume(&vertices, &triangles);
    let (plain_v, plain_t) = load();
    let plain = solid_volume(&plain_v, &plain_t);
    let (ro, half_width, far, height) = (20.0f64, 10.0f64, 139.0f64, 15.0f64);
    let step = 3f64.to_radians();
    // The part of the stem's footprint inside the tube's polygon: 20 facet triangles from
    // the axis, and the two triangles between the ±30° vertices and the side planes.
    let inside =
        20.0 * 0.5 * ro * ro * step.sin() + 2.0 * 0.5 * half_width * ro * 30f64.to_radians().cos();
    let stem = height * (2.0 * half_width * far - inside);
    let expected = plain + 2.0 * stem;
    assert!(
        (volume - expected).abs() < 1e-4 * expected,
        "volume {volume} mm³, expected {expected} (holder {plain} + 2 × {stem})"
    );
}

/// Checks that the mesh is one closed, manifold, consistently oriented shell of sphere
/// topology and returns its enclosed volume (mm³).
fn solid_volume(vertices: &[[f32; 3]], triangles: &[[usize; 3]]) -> f64 {
    // Every directed edge once, and its reverse once: each edge has exactly two faces of
    // opposite orientation (closed, manifold, consistently oriented).
    let mut directed: HashMap<(usize, usize), usize> = HashMap::new();
    for t in triangles {
        assert!(
            t[0] != t[1] && t[1] != t[2] && t[0] != t[2],
            "degenerate {t:?}"
        );
        for k in 0..3 {
            *directed.entry((t[k], t[(k + 1) % 3])).or_default() += 1;
        }
    }
    let bad: Vec<_> = directed
        .iter()
        .filter(|(&(a, b), &n)| n != 1 || directed.get(&(b, a)) != Some(&1))
        .take(5)
        .collect();
    assert!(
        bad.is_empty(),
        "{} edges not shared by two opposite faces, e.g. {bad:?}",
        directed
            .iter()
            .filter(|(&(a, b), &n)| n != 1 || directed.get(&(b, a)) != Some(&1))
            .count()
    );
    // One connected piece.
    let mut parent: Vec<usize> = (0..vertices.len()).collect();
    fn root(parent: &mut [usize], mut v: usize) -> usize {
        while parent[v] != v {
            parent[v] = parent[parent[v]];
            v = parent[v];
        }
        v
    }
    for t in triangles {
        for k in 1..3 {
            let (a, b) = (root(&mut parent, t[0]), root(&mut parent, t[k]));
            parent[a] = b;
        }
    }
    let pieces = (0..vertices.len())
        .filter(|&v| root(&mut parent, v) == v)
        .count();
    assert_eq!(pieces, 1, "the mesh has {pieces} separate shells");
    // A sphere-like solid: V − E + F = 2.
    let edges = directed.len() / 2;
    assert_eq!(
        vertices.len() as i64 - edges as i64 + triangles.len() as i64,
        2
    );
    // Positive enclosed volume (outward faces).
    let volume: f64 = triangles
        .iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| vertices[i].map(f64::from));
            (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
                + a[2] * (b[0] * c[1] - b[1] * c[0]))
                / 6.0
        })
        .sum();
    assert!(volume > 0.0, "volume {volume} mm³");
    volume
}

#[test]
fn nothing_of_the_holder_reaches_into_the_bore() {
    // The bore: radius 17.5 mm, w from −28 to 28 mm (holder.json); the lid's underside
    // closes it at w = 28. The bore wall is a polygon, whose flat faces lie up to its sag
    // (well under 0.05 mm for a fine tessellation) inside the circle.
    let (vertices, triangles) = load();
    for t in &triangles {
        // Test each triangle's vertices and centroid: a face inside the bore would have
        // one of them strictly inside.
        let c: [f32; 3] =
            std::array::from_fn(|k| t.iter().map(|&i| vertices[i][k]).sum::<f32>() / 3.0);
        for p in t.iter().map(|&i| vertices[i]).chain([c]) {
            let inside = p[0].hypot(p[1]) < 17.45 && p[2].abs() < 28.0 - 1e-3;
            assert!(!inside, "{p:?} lies in the bore");
        }
    }
}
