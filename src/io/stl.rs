//! STL meshes (ASCII or binary) read for collision shapes: a robot link's mesh named by
//! its URDF and a lab obstacle named by its setup. Each caller applies its own units.

use crate::error::{Error, Result};
use std::io::{Read, Seek};
use std::path::Path;

/// A triangle mesh as the STL file holds it, coordinates as f64.
#[derive(Debug, Clone, PartialEq)]
pub struct StlMesh {
    /// Vertex positions, in the file's units times every [`StlMesh::scaled`] factor.
    pub vertices: Vec<[f64; 3]>,
    /// Vertex indices of each triangle.
    pub triangles: Vec<[u32; 3]>,
}

impl StlMesh {
    /// Reads the STL file at `path`.
    pub fn read_file(path: &Path) -> Result<StlMesh> {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        StlMesh::from_reader(&mut std::io::BufReader::new(file), path)
    }

    /// Reads STL bytes held in memory (a built-in asset); `path` names them in messages.
    pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<StlMesh> {
        StlMesh::from_reader(&mut std::io::Cursor::new(bytes), path)
    }

    fn from_reader<R: Read + Seek>(reader: &mut R, path: &Path) -> Result<StlMesh> {
        let mesh = stl_io::read_stl(reader)
            .map_err(|e| Error::file(path, format!("not a readable STL file: {e}")))?;
        if mesh.faces.is_empty() {
            return Err(Error::file(path, "the STL file has no triangles"));
        }
        Ok(StlMesh {
            vertices: mesh
                .vertices
                .iter()
                .map(|v| v.0.map(|x| x as f64))
                .collect(),
            triangles: mesh
                .faces
                .iter()
                .map(|f| f.vertices.map(|v| v as u32))
                .collect(),
        })
    }

    /// The mesh with every vertex coordinate multiplied by its axis's factor (a scale or
    /// a unit conversion).
    pub fn scaled(mut self, factor: [f64; 3]) -> StlMesh {
        for v in &mut self.vertices {
            for (x, f) in v.iter_mut().zip(factor) {
                *x *= f;
            }
        }
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TETRAHEDRON: &str = "solid t\n\
        facet normal 0 0 -1\nouter loop\nvertex 0 0 0\nvertex 0 1 0\nvertex 1 0 0\nendloop\nendfacet\n\
        facet normal 0 -1 0\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 0 1\nendloop\nendfacet\n\
        facet normal -1 0 0\nouter loop\nvertex 0 0 0\nvertex 0 0 1\nvertex 0 1 0\nendloop\nendfacet\n\
        facet normal 1 1 1\nouter loop\nvertex 1 0 0\nvertex 0 1 0\nvertex 0 0 1\nendloop\nendfacet\n\
        endsolid t\n";

    #[test]
    fn ascii_and_binary_stl_read_the_same_scaled_mesh() {
        let ascii = StlMesh::from_bytes(TETRAHEDRON.as_bytes(), Path::new("t.stl")).unwrap();
        assert_eq!(ascii.triangles.len(), 4);
        assert_eq!(ascii.vertices.len(), 4);
        let mut binary = Vec::new();
        let triangles: Vec<stl_io::Triangle> = ascii
            .triangles
            .iter()
            .map(|t| stl_io::Triangle {
                normal: stl_io::Normal::new([0.0; 3]),
                vertices: t
                    .map(|i| stl_io::Vertex::new(ascii.vertices[i as usize].map(|x| x as f32))),
            })
            .collect();
        stl_io::write_stl(&mut binary, triangles.iter()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.stl");
        std::fs::write(&path, &binary).unwrap();
        let read = StlMesh::read_file(&path)
            .unwrap()
            .scaled([2.0, 3.0, 1000.0]);
        let extent = |axis: usize| {
            read.vertices
                .iter()
                .map(|v| v[axis])
                .fold(f64::NEG_INFINITY, f64::max)
        };
        assert_eq!([extent(0), extent(1), extent(2)], [2.0, 3.0, 1000.0]);
        assert_eq!(read.triangles.len(), 4);
    }

    #[test]
    fn missing_garbled_or_empty_stl_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = StlMesh::read_file(&dir.path().join("nope.stl")).unwrap_err();
        assert!(missing.to_string().contains("nope.stl"), "{missing}");
        let garbled = StlMesh::from_bytes(b"solid x\nfacet banana\n", Path::new("bad.stl"))
            .unwrap_err()
            .to_string();
        assert!(
            garbled.contains("bad.stl") && garbled.contains("STL"),
            "{garbled}"
        );
        let empty = StlMesh::from_bytes(b"solid e\nendsolid e\n", Path::new("empty.stl"))
            .unwrap_err()
            .to_string();
        assert!(
            empty.contains("empty.stl") && empty.contains("no triangles"),
            "{empty}"
        );
    }
}
