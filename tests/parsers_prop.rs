//! Property tests of every parser of outside data: scan.json, calibration.json,
//! setup.json, trajectory.json, TIFF frames (arbitrary bytes, valid files with mutated
//! bytes, headers with arbitrary fields), MetaImage headers, PLY, STL, URDF and joint CSV.
//! None may panic or abort; each parses or returns an error naming its file. Allocation is
//! bounded by what the file holds or the caller expects (a TIFF by the expected detector
//! size, a MetaImage by its raw file's length, a PLY by its body): the header-bomb cases
//! declare up to 2³² × 2³² elements and would abort the test process otherwise.
//! Case counts are bounded so each property runs in well under a second or two.

use proptest::prelude::*;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

const SETUP: &str = r#"{"sdd_mm": 2160, "detector": {"cols": 16, "rows": 12,
    "pixel_mm": [0.6, 0.6], "principal_px": [7.5, 5.5]},
    "robot": {"base_pose": {"rz_ry_rx_deg": [0, 0, 0], "t_mm": [0, 600, 400]},
              "holder_in_flange": {"rz_ry_rx_deg": [0, 0, 0], "t_mm": [0, 0, 100]}}}"#;

/// Values a hostile or careless file puts where a number, list or object belongs.
fn hostile_values() -> Vec<Value> {
    vec![
        json!(0),
        json!(-1),
        json!(1e308),
        json!(-1e308),
        json!(1e-300),
        json!(u64::MAX),
        json!(4294967296u64),
        json!(null),
        json!([]),
        json!([1e308, 1e308, 1e308]),
        json!({}),
        json!("x"),
        json!(true),
        json!(0.5),
    ]
}

/// Every leaf of a JSON value, as a path of keys / indices.
fn leaves(v: &Value, prefix: Vec<Value>, out: &mut Vec<Vec<Value>>) {
    match v {
        Value::Object(m) => m.iter().for_each(|(k, c)| {
            let mut p = prefix.clone();
            p.push(json!(k));
            out.push(p.clone());
            leaves(c, p, out)
        }),
        Value::Array(a) => a.iter().enumerate().for_each(|(i, c)| {
            let mut p = prefix.clone();
            p.push(json!(i));
            out.push(p.clone());
            leaves(c, p, out)
        }),
        _ => {}
    }
}

fn at<'a>(v: &'a mut Value, path: &[Value]) -> &'a mut Value {
    path.iter().fold(v, |v, k| match k {
        Value::String(s) => &mut v[s.as_str()],
        Value::Number(n) => &mut v[n.as_u64().unwrap() as usize],
        _ => unreachable!(),
    })
}

/// `template` with some of its fields (picked by the indices) replaced by hostile values,
/// or removed (an odd pick); the text optionally truncated.
fn mutated(template: &str, picks: &[(usize, usize)], truncate: Option<usize>) -> String {
    let mut v: Value = serde_json::from_str(template).unwrap();
    let hostile = hostile_values();
    for &(leaf, value) in picks {
        let mut paths = Vec::new();
        leaves(&v, vec![], &mut paths);
        if paths.is_empty() {
            break;
        }
        let path = &paths[leaf % paths.len()];
        if value % 5 == 4 {
            let (last, parent) = path.split_last().unwrap();
            if let (Value::String(k), Value::Object(m)) = (last, at(&mut v, parent)) {
                m.remove(k);
                continue;
            }
        }
        *at(&mut v, path) = hostile[value % hostile.len()].clone();
    }
    let text = v.to_string();
    match truncate {
        Some(n) => text.chars().take(n % (text.len() + 1)).collect(),
        None => text,
    }
}

fn picks() -> impl Strategy<Value = (Vec<(usize, usize)>, Option<usize>)> {
    (
        prop::collection::vec((any::<usize>(), any::<usize>()), 1..4),
        prop::option::weighted(0.2, any::<usize>()),
    )
}

fn file_in(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// Asserts an error names the file.
fn names_file<T>(result: Result<T, robct::Error>, name: &str) {
    if let Err(e) = result {
        let text = e.to_string();
        assert!(text.contains(name), "{text}");
    }
}

fn scan_template() -> String {
    json!({"setup": serde_json::from_str::<Value>(SETUP).unwrap(), "holder": "holder.json",
        "values": "counts", "flat": "flat.tif", "dark": "dark.tif",
        "frames": [{"file": "frame_0000.tif", "pose": {"rz_ry_rx_deg": [0, 0, 90], "t_mm": [0, 0, 400]},
                    "joints_rad": [0, 0, 0, -1.5, 0, 1.5, 0.7]},
                   {"file": "frame_0001.tif", "joints_rad": [0, 0, 0, -1.5, 0, 1.5, 0.8]}]})
    .to_string()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn scan_json_parses_or_names_the_file((p, t) in picks()) {
        let dir = tempfile::tempdir().unwrap();
        let path = file_in(dir.path(), "scan.json", mutated(&scan_template(), &p, t).as_bytes());
        names_file(robct::io::manifest::LoadedScan::load(&path), "scan.json");
    }

    #[test]
    fn calibration_json_parses_or_names_the_file((p, t) in picks()) {
        let template = json!({"setup": serde_json::from_str::<Value>(SETUP).unwrap(), "holder": "h.json",
            "scan": "scan/scan.json", "frames": [{"file": "frame_0000.tif", "status": "ok",
            "pose": {"rz_ry_rx_deg": [0, 0, 90], "t_mm": [0, 0, 400]}, "pose_std": {"t_mm": [0.1, 0.1, 0.1]}}]});
        let dir = tempfile::tempdir().unwrap();
        let path = file_in(dir.path(), "calibration.json", mutated(&template.to_string(), &p, t).as_bytes());
        names_file(robct::io::manifest::LoadedCalibration::load(&path), "calibration.json");
    }

    #[test]
    fn setup_json_parses_or_names_the_file((p, t) in picks()) {
        let template = std::fs::read_to_string("examples/setup.json").unwrap();
        let text = mutated(&template, &p, t);
        names_file(robct::geometry::Setup::from_json_str(&text, Path::new("lab.json")), "lab.json");
    }

    #[test]
    fn trajectory_json_parses_or_names_the_file((p, t) in picks(), which in 0usize..4) {
        let name = ["circle", "helix", "orientations", "sphere"][which];
        let template = std::fs::read_to_string(format!("examples/trajectory_{name}.json")).unwrap();
        let text = mutated(&template, &p, t);
        names_file(robct::robot::trajectory::Trajectory::from_json_str(&text, Path::new("t.json")), "t.json");
    }

    #[test]
    fn joint_csv_parses_or_names_the_file(text in "[0-9eE.,;# \\-+a-z\\n\\[\\]{}:\"]{0,200}") {
        if let Err(e) = robct::io::joints::parse_joints(&text, Path::new("joints.csv")) {
            let text = format!("{e:#}");
            prop_assert!(text.contains("joints.csv"), "{}", text);
        }
    }
}

/// A valid 16 × 12 16-bit TIFF, compressed as `compression` (0 none, 1 LZW, 2 deflate).
fn valid_tiff(compression: u8) -> Vec<u8> {
    use tiff::encoder::{colortype::Gray16, Compression, TiffEncoder};
    let mut bytes = std::io::Cursor::new(Vec::new());
    let data: Vec<u16> = (0..16 * 12).map(|i| (i * 331 % 60000) as u16).collect();
    let c = [
        Compression::Uncompressed,
        Compression::Lzw,
        Compression::Deflate(Default::default()),
    ];
    TiffEncoder::new(&mut bytes)
        .unwrap()
        .with_compression(c[compression as usize % 3])
        .write_image::<Gray16>(16, 12, &data)
        .unwrap();
    bytes.into_inner()
}

/// A TIFF header with the given fields and one strip of `strip` bytes.
fn tiff_header(fields: &[(u16, u16, u32)], strip: &[u8]) -> Vec<u8> {
    let mut b = b"II*\0".to_vec();
    b.extend_from_slice(&8u32.to_le_bytes());
    b.extend_from_slice(&(fields.len() as u16).to_le_bytes());
    for &(tag, kind, value) in fields {
        b.extend_from_slice(&tag.to_le_bytes());
        b.extend_from_slice(&kind.to_le_bytes());
        b.extend_from_slice(&1u32.to_le_bytes());
        b.extend_from_slice(&value.to_le_bytes());
    }
    b.extend_from_slice(&0u32.to_le_bytes());
    b.extend_from_slice(strip);
    b
}

fn decode(bytes: Vec<u8>, expected: Option<(usize, usize)>) {
    let result =
        robct::io::tiff::decode_tiff(std::io::Cursor::new(bytes), Path::new("f.tif"), expected);
    match result {
        Ok(frame) => {
            if let Some((c, r)) = expected {
                assert_eq!((frame.image.cols, frame.image.rows), (c, r));
            }
        }
        Err(e) => assert!(e.to_string().contains("f.tif"), "{e}"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn tiff_from_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..400), le in any::<bool>()) {
        let mut b = if le { b"II*\0".to_vec() } else { b"MM\0*".to_vec() };
        b.extend(bytes);
        decode(b, Some((16, 12)));
    }

    #[test]
    fn tiff_with_mutated_bytes(compression in 0u8..3, edits in prop::collection::vec((any::<usize>(), any::<u8>()), 1..8)) {
        let mut b = valid_tiff(compression);
        for (at, value) in edits {
            let n = b.len();
            b[at % n] = value;
        }
        decode(b, Some((16, 12)));
    }

    #[test]
    fn tiff_headers_with_arbitrary_fields(
        cols in any::<u32>(), rows in any::<u32>(), bits in prop::sample::select(vec![1u32, 8, 16, 32, 64, 0, 7]),
        compression in prop::sample::select(vec![1u32, 5, 8, 32773, 7, 0]),
        per_strip in any::<u32>(), count in any::<u32>(), format in 0u32..5, spp in 0u32..4,
        strip in prop::collection::vec(any::<u8>(), 0..64),
    ) {
        let fields = [
            (256, 4, cols), (257, 4, rows), (258, 4, bits), (259, 4, compression), (262, 4, 1),
            (273, 4, 8 + 2 + 10 * 12 + 4), (277, 4, spp), (278, 4, per_strip), (279, 4, count),
            (339, 4, format),
        ];
        decode(tiff_header(&fields, &strip), Some((16, 12)));
        decode(tiff_header(&fields, &strip), Some((cols as usize, rows as usize)));
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 96, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn metaimage_headers(
        dims in prop::collection::vec(prop::sample::select(vec!["0", "1", "2", "3", "-1", "4294967296", "18446744073709551615", "x", "1e3"]), 0..5),
        spacing in prop::sample::select(vec!["1 1 1", "0 0 0", "1e-300 1 1", "1e308 1 1", "nan 1 1", "inf 1 1", "1 1", ""]),
        offset in prop::sample::select(vec!["0 0 0", "-inf 0 0", "1e308 1e308 1e308", "nan nan nan", "0"]),
        element in prop::sample::select(vec!["MET_FLOAT", "MET_DOUBLE", "MET_USHORT", "MET_SHORT", "MET_UCHAR", "MET_INT", ""]),
        ndims in prop::sample::select(vec!["3", "2", "4", ""]),
        raw_len in 0usize..300,
        extra in prop::sample::select(vec!["", "CompressedData = True\n", "TransformMatrix = 0 1 0 1 0 0 0 0 1\n", "BinaryDataByteOrderMSB = True\n", "ElementDataFile = ../../etc/passwd\n"]),
    ) {
        let dir = tempfile::tempdir().unwrap();
        let header = format!("ObjectType = Image\nNDims = {ndims}\nDimSize = {}\nElementSpacing = {spacing}\nOffset = {offset}\n{extra}ElementType = {element}\nElementDataFile = v.raw\n", dims.join(" "));
        let mhd = file_in(dir.path(), "v.mhd", header.as_bytes());
        file_in(dir.path(), "v.raw", &vec![1u8; raw_len]);
        match robct::io::mhd::read_volume(&mhd) {
            Ok(v) => {
                prop_assert_eq!(v.data.len(), v.grid.len());
                prop_assert!(v.grid.voxel_mm.iter().all(|s| s.is_finite() && *s > 0.0));
                prop_assert!(v.grid.origin_mm.iter().all(|o| o.is_finite()));
            }
            Err(e) => {
                let text = e.to_string();
                prop_assert!(text.contains("v.mhd") || text.contains("v.raw") || text.contains("passwd"), "{}", text);
            }
        }
    }

    #[test]
    fn ply_headers_and_bodies(
        binary in any::<bool>(), count in prop::sample::select(vec![0usize, 1, 3, 1000, usize::MAX / 2, usize::MAX]),
        face_count in prop::sample::select(vec![0usize, 2, usize::MAX / 4, usize::MAX]),
        faces_first in any::<bool>(), ty in prop::sample::select(vec!["float", "double", "uchar", "int", "bogus"]),
        body in prop::collection::vec(any::<u8>(), 0..120),
    ) {
        let face = format!("element face {face_count}\nproperty uchar red\n");
        let vertex = format!("element vertex {count}\nproperty {ty} x\nproperty {ty} y\nproperty {ty} z\n");
        let format = if binary { "binary_little_endian" } else { "ascii" };
        let elements = if faces_first { format!("{face}{vertex}") } else { format!("{vertex}{face}") };
        let mut bytes = format!("ply\nformat {format} 1.0\n{elements}end_header\n").into_bytes();
        bytes.extend(body);
        let _ = robct::io::pointcloud::parse_ply(&bytes, Path::new("fuzz.ply"));
    }

    #[test]
    fn ply_from_arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..300)) {
        let mut b = b"ply\n".to_vec();
        b.extend(bytes);
        let _ = robct::io::pointcloud::parse_ply(&b, Path::new("fuzz.ply"));
    }
}

/// A setup whose only obstacle is the mesh `file`.
fn mesh_setup(file: &Path) -> robct::geometry::Setup {
    let text = json!({"sdd_mm": 2160, "detector": {"cols": 16, "rows": 12, "pixel_mm": [0.6, 0.6],
        "principal_px": [7.5, 5.5]}, "obstacles": [{"name": "m", "kind": "mesh", "file": file, "scale_to_mm": 1.0,
        "pose": {"rz_ry_rx_deg": [0, 0, 0], "t_mm": [2000, 2000, 2000]}}]});
    serde_json::from_value(text).unwrap()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn stl_meshes(
        ascii in any::<bool>(), triangles in prop::sample::select(vec![0u32, 1, 2, 1000, u32::MAX]),
        body in prop::collection::vec(any::<u8>(), 0..200),
    ) {
        let dir = tempfile::tempdir().unwrap();
        let mut bytes = if ascii {
            b"solid m\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\n".to_vec()
        } else {
            let mut b = vec![0u8; 80];
            b.extend_from_slice(&triangles.to_le_bytes());
            b
        };
        bytes.extend(body);
        let path = file_in(dir.path(), "m.stl", &bytes);
        let result = robct::robot::scene::Scene::from_setup(&mesh_setup(&path), 10.0);
        if let Err(e) = result {
            prop_assert!(e.to_string().contains("m.stl"), "{}", e);
        }
    }

    #[test]
    fn urdf_with_mutated_numbers_and_tags(edits in prop::collection::vec((any::<usize>(), 0usize..8), 1..5)) {
        let mut text = std::fs::read_to_string("assets/panda.urdf").unwrap();
        let replacements = ["1e308", "-1e308", "nan", "", "0 0", "<", "\"", "inf"];
        for (at, r) in edits {
            let positions: Vec<usize> = text.match_indices('"').map(|(i, _)| i).collect();
            let start = positions[at % positions.len()] + 1;
            let end = text[start..].find('"').map_or(text.len(), |e| start + e);
            text.replace_range(start..end, replacements[r]);
        }
        let result = robct::robot::RobotModel::from_urdf_str(
            &text, Path::new("assets/panda.urdf"),
            robct::robot::model::PANDA_FLANGE_LINK, robct::robot::model::PANDA_HOLDER_LINK);
        if let Err(e) = result {
            prop_assert!(e.to_string().contains("panda.urdf"), "{}", e);
        }
    }
}
