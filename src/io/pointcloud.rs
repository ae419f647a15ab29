//! Point-cloud files (depth cameras watching the arm): PLY (ascii and binary
//! little-endian) and plain `x y z` text, read as points for the collision scene.

use crate::error::{Error, Result};
use nalgebra::Point3;
use std::path::Path;

/// Reads a point cloud: PLY when the extension is `.ply` (any case), otherwise text with
/// one point per line (`x y z`, separated by spaces, tabs or commas; further columns such
/// as colours ignored; empty lines and lines starting with `#` or `//` skipped).
/// Coordinates are returned as read (the caller scales and places them).
pub fn read_points(path: &Path) -> Result<Vec<Point3<f64>>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let is_ply = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("ply"));
    let points = if is_ply {
        parse_ply(&bytes, path)?
    } else {
        let text = std::str::from_utf8(&bytes)
            .map_err(|_| Error::file(path, "not a text point cloud (invalid UTF-8)"))?;
        parse_xyz(text, path)?
    };
    if points.is_empty() {
        return Err(Error::file(path, "the point cloud has no points"));
    }
    Ok(points)
}

/// Parses `x y z` text (see [`read_points`]); `path` names the file in messages, which
/// also name the line.
pub fn parse_xyz(text: &str, path: &Path) -> Result<Vec<Point3<f64>>> {
    xyz_points(text).map_err(|m| Error::file(path, m))
}

/// The points of `x y z` text, or what is wrong and on which line.
fn xyz_points(text: &str) -> std::result::Result<Vec<Point3<f64>>, String> {
    let mut points = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() || line.starts_with('#') || line.starts_with("//") {
            continue;
        }
        let mut fields = line
            .split(|c: char| c.is_whitespace() || c == ',')
            .filter(|f| !f.is_empty());
        let mut xyz = [0.0; 3];
        for (k, v) in xyz.iter_mut().enumerate() {
            let field = fields
                .next()
                .ok_or_else(|| format!("line {}: expected x y z, found {} numbers", i + 1, k))?;
            *v = field
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("line {}: `{field}` is not a finite number", i + 1))?;
        }
        points.push(Point3::from(xyz));
    }
    Ok(points)
}

/// A PLY scalar property type.
#[derive(Debug, Clone, Copy)]
enum PlyType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PlyType {
    fn parse(name: &str) -> Option<PlyType> {
        Some(match name {
            "char" | "int8" => PlyType::I8,
            "uchar" | "uint8" => PlyType::U8,
            "short" | "int16" => PlyType::I16,
            "ushort" | "uint16" => PlyType::U16,
            "int" | "int32" => PlyType::I32,
            "uint" | "uint32" => PlyType::U32,
            "float" | "float32" => PlyType::F32,
            "double" | "float64" => PlyType::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            PlyType::I8 | PlyType::U8 => 1,
            PlyType::I16 | PlyType::U16 => 2,
            PlyType::I32 | PlyType::U32 | PlyType::F32 => 4,
            PlyType::F64 => 8,
        }
    }

    fn read_le(self, b: &[u8]) -> f64 {
        match self {
            PlyType::I8 => b[0] as i8 as f64,
            PlyType::U8 => b[0] as f64,
            PlyType::I16 => i16::from_le_bytes([b[0], b[1]]) as f64,
            PlyType::U16 => u16::from_le_bytes([b[0], b[1]]) as f64,
            PlyType::I32 => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            PlyType::U32 => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            PlyType::F32 => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
            PlyType::F64 => f64::from_le_bytes(b[..8].try_into().expect("8 bytes")),
        }
    }
}

/// One element of a PLY header: its name, count and scalar properties (a list property
/// is recorded as `None`, which robct accepts only after the vertices).
struct PlyElement {
    name: String,
    count: usize,
    properties: Vec<(String, Option<PlyType>)>,
}

/// Parses a PLY file (ascii 1.0 or binary_little_endian 1.0) and returns its vertices'
/// x, y, z; `path` names the file in messages.
pub fn parse_ply(bytes: &[u8], path: &Path) -> Result<Vec<Point3<f64>>> {
    ply_points(bytes).map_err(|m| Error::file(path, m))
}

/// A PLY header: binary (little-endian) or ascii, and its elements in file order.
struct PlyHeader {
    binary: bool,
    elements: Vec<PlyElement>,
}

/// Where the vertices are: their element's index and the x, y, z property indices.
struct VertexLayout {
    index: usize,
    xyz: [usize; 3],
}

/// The vertices of PLY bytes, or what is wrong with them.
fn ply_points(bytes: &[u8]) -> std::result::Result<Vec<Point3<f64>>, String> {
    let header_end = find_header_end(bytes)
        .ok_or("not a PLY file: no `end_header` line within the first 64 kB")?;
    let header = std::str::from_utf8(&bytes[..header_end.0])
        .map_err(|_| "PLY header is not ASCII text".to_string())?;
    let header = parse_header(header)?;
    let layout = vertex_layout(&header.elements)?;
    let body = &bytes[header_end.1..];
    let skip_rows = header.elements[..layout.index]
        .iter()
        .try_fold(0usize, |sum, e| sum.checked_add(e.count))
        .ok_or("PLY element counts overflow")?;
    if header.binary {
        binary_vertices(body, &header.elements, &layout)
    } else {
        ascii_vertices(body, &header.elements[layout.index], skip_rows, &layout)
    }
}

/// The format and elements of the header text.
fn parse_header(header: &str) -> std::result::Result<PlyHeader, String> {
    let mut lines = header.lines().map(str::trim);
    if lines.next() != Some("ply") {
        return Err("not a PLY file: the first line is not `ply`".into());
    }
    let mut binary = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    for line in lines {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["format", "ascii", _] => binary = Some(false),
            ["format", "binary_little_endian", _] => binary = Some(true),
            ["format", other, _] => {
                return Err(format!(
                    "PLY format `{other}` is not supported (use ascii or binary_little_endian)"
                ))
            }
            ["element", name, count] => elements.push(PlyElement {
                name: name.to_string(),
                count: count
                    .parse()
                    .map_err(|_| format!("PLY element `{name}` has a bad count `{count}`"))?,
                properties: Vec::new(),
            }),
            ["property", "list", ..] => elements
                .last_mut()
                .ok_or("PLY property before any element")?
                .properties
                .push((words.last().unwrap_or(&"").to_string(), None)),
            ["property", ty, name] => {
                let ty = PlyType::parse(ty)
                    .ok_or_else(|| format!("PLY property `{name}` has unknown type `{ty}`"))?;
                elements
                    .last_mut()
                    .ok_or("PLY property before any element")?
                    .properties
                    .push((name.to_string(), Some(ty)));
            }
            _ => {}
        }
    }
    let binary = binary.ok_or("PLY header has no `format` line")?;
    Ok(PlyHeader { binary, elements })
}

/// The vertex element and its x, y, z; refuses list properties up to and in it.
fn vertex_layout(elements: &[PlyElement]) -> std::result::Result<VertexLayout, String> {
    let index = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or("PLY file has no `element vertex`")?;
    if let Some(e) = elements[..index]
        .iter()
        .find(|e| e.properties.iter().any(|p| p.1.is_none()))
    {
        return Err(format!(
            "PLY element `{}` with a list property comes before the vertices (not supported)",
            e.name
        ));
    }
    let vertex = &elements[index];
    if vertex.properties.iter().any(|p| p.1.is_none()) {
        return Err("PLY vertex element has a list property (not supported)".into());
    }
    let axis = |n: &str| {
        vertex
            .properties
            .iter()
            .position(|p| p.0 == n)
            .ok_or_else(|| format!("PLY vertex element has no property `{n}`"))
    };
    Ok(VertexLayout {
        index,
        xyz: [axis("x")?, axis("y")?, axis("z")?],
    })
}

/// The vertices of a binary little-endian body.
fn binary_vertices(
    body: &[u8],
    elements: &[PlyElement],
    layout: &VertexLayout,
) -> std::result::Result<Vec<Point3<f64>>, String> {
    let vertex = &elements[layout.index];
    let row_size = |e: &PlyElement| -> usize {
        e.properties
            .iter()
            .map(|p| p.1.map_or(0, PlyType::size))
            .sum()
    };
    let overflow = || "PLY element sizes overflow".to_string();
    let skip = elements[..layout.index]
        .iter()
        .try_fold(0usize, |sum, e| {
            sum.checked_add(e.count.checked_mul(row_size(e))?)
        })
        .ok_or_else(overflow)?;
    let stride = row_size(vertex);
    let mut offsets = Vec::with_capacity(vertex.properties.len());
    let mut o = 0;
    for p in &vertex.properties {
        offsets.push(o);
        o += p.1.map_or(0, PlyType::size);
    }
    let need = vertex
        .count
        .checked_mul(stride)
        .and_then(|n| n.checked_add(skip))
        .ok_or_else(overflow)?;
    if body.len() < need {
        return Err(format!(
            "PLY body is truncated: {} vertices need {need} bytes, found {}",
            vertex.count,
            body.len()
        ));
    }
    // A header's count is only a claim: reserve no more than the body could hold.
    let mut points = Vec::with_capacity(vertex.count.min(body.len() / 3));
    for i in 0..vertex.count {
        let row = &body[skip + i * stride..skip + (i + 1) * stride];
        let mut xyz = [0.0; 3];
        for (k, &pi) in layout.xyz.iter().enumerate() {
            let ty = vertex.properties[pi].1.expect("scalar property");
            xyz[k] = ty.read_le(&row[offsets[pi]..]);
        }
        if !xyz.iter().all(|v| v.is_finite()) {
            return Err(format!("PLY vertex {i} is not finite"));
        }
        points.push(Point3::from(xyz));
    }
    Ok(points)
}

/// The vertices of an ascii body: one row per element item, the vertices' after the
/// `skip_rows` rows of the elements before them.
fn ascii_vertices(
    body: &[u8],
    vertex: &PlyElement,
    skip_rows: usize,
    layout: &VertexLayout,
) -> std::result::Result<Vec<Point3<f64>>, String> {
    let text = std::str::from_utf8(body).map_err(|_| "PLY ascii body is not text".to_string())?;
    let mut rows = text.lines().map(str::trim).filter(|l| !l.is_empty());
    if skip_rows > 0 {
        rows.nth(skip_rows - 1);
    }
    // A header's count is only a claim: reserve no more than the body could hold.
    let mut points = Vec::with_capacity(vertex.count.min(body.len() / 3));
    for i in 0..vertex.count {
        let row = rows
            .next()
            .ok_or_else(|| format!("PLY body ends after {i} of {} vertices", vertex.count))?;
        let values: Vec<&str> = row.split_whitespace().collect();
        let mut xyz = [0.0; 3];
        for (k, &pi) in layout.xyz.iter().enumerate() {
            xyz[k] = values
                .get(pi)
                .and_then(|v| v.parse::<f64>().ok())
                .filter(|v| v.is_finite())
                .ok_or_else(|| format!("PLY vertex {i}: bad or missing value"))?;
        }
        points.push(Point3::from(xyz));
    }
    Ok(points)
}

/// (end of the header text, start of the body) in bytes.
fn find_header_end(bytes: &[u8]) -> Option<(usize, usize)> {
    let limit = bytes.len().min(65536);
    let marker = b"end_header";
    let pos = bytes[..limit]
        .windows(marker.len())
        .position(|w| w == marker)?;
    let mut body = pos + marker.len();
    if bytes.get(body) == Some(&b'\r') {
        body += 1;
    }
    if bytes.get(body) == Some(&b'\n') {
        body += 1;
    }
    Some((pos, body))
}

#[cfg(test)]
mod tests {
    use super::*;

    const PTS: [[f64; 3]; 3] = [[1.0, 2.0, 3.0], [-4.5, 0.25, 1e3], [0.0, -7.0, 2.5]];

    fn expect_pts(points: &[Point3<f64>]) {
        assert_eq!(points.len(), 3);
        for (p, q) in points.iter().zip(PTS) {
            assert!(
                (p.coords - Point3::from(q).coords).norm() < 1e-12,
                "{p} vs {q:?}"
            );
        }
    }

    #[test]
    fn reads_ascii_ply_with_extra_properties_and_faces() {
        let mut text = String::from(
            "ply\nformat ascii 1.0\ncomment from a camera\nelement vertex 3\n\
             property float x\nproperty float y\nproperty float z\nproperty uchar red\n\
             element face 1\nproperty list uchar int vertex_indices\nend_header\n",
        );
        for p in PTS {
            text.push_str(&format!("{} {} {} 255\n", p[0], p[1], p[2]));
        }
        text.push_str("3 0 1 2\n");
        expect_pts(&parse_ply(text.as_bytes(), Path::new("cam.ply")).unwrap());
    }

    #[test]
    fn reads_binary_little_endian_ply_with_mixed_types() {
        let mut bytes = b"ply\r\nformat binary_little_endian 1.0\r\nelement vertex 3\r\n\
            property uchar flags\r\nproperty double x\r\nproperty float y\r\nproperty double z\r\n\
            end_header\r\n"
            .to_vec();
        for p in PTS {
            bytes.push(7);
            bytes.extend_from_slice(&p[0].to_le_bytes());
            bytes.extend_from_slice(&(p[1] as f32).to_le_bytes());
            bytes.extend_from_slice(&p[2].to_le_bytes());
        }
        expect_pts(&parse_ply(&bytes, Path::new("cam.ply")).unwrap());
    }

    #[test]
    fn truncated_binary_ply_is_an_error() {
        let mut bytes = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\n\
            property float x\nproperty float y\nproperty float z\nend_header\n"
            .to_vec();
        bytes.extend_from_slice(&[0u8; 12]);
        let err = parse_ply(&bytes, Path::new("short.ply"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("short.ply") && err.contains("truncated"),
            "{err}"
        );
    }

    #[test]
    fn big_endian_ply_is_refused_by_name() {
        let header = b"ply\nformat binary_big_endian 1.0\nelement vertex 0\nend_header\n";
        let err = parse_ply(header, Path::new("big.ply"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("big.ply") && err.contains("binary_big_endian"),
            "{err}"
        );
    }

    #[test]
    fn reads_xyz_text_with_commas_comments_and_colours() {
        let text = "# x y z\n1 2 3\n\n-4.5,0.25,1000 9 9 9\n0\t-7\t2.5\n";
        expect_pts(&parse_xyz(text, Path::new("cam.xyz")).unwrap());
        let err = parse_xyz("1 2 3\n4 five 6\n", Path::new("cam.xyz"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("cam.xyz") && err.contains("line 2") && err.contains("five"),
            "{err}"
        );
    }

    #[test]
    fn unreadable_cloud_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cam.xyz");
        std::fs::write(&path, "1 2\n").unwrap();
        let err = read_points(&path).unwrap_err().to_string();
        assert!(err.contains("cam.xyz") && err.contains("line 1"), "{err}");
        let err = read_points(&dir.path().join("missing.ply"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("missing.ply"), "{err}");
    }
}
