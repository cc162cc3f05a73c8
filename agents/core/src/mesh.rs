//! Triangle meshes from OBJ and STL bytes, so a user can bring a real
//! building model. Parsing takes bytes, never paths (the caller reads the
//! file); malformed input is a [`CoreError::Mesh`] naming the line.

use nalgebra::Vector3;

use crate::error::CoreError;

/// An indexed triangle mesh.
#[derive(Debug, Clone, Default)]
pub struct TriangleMesh {
    /// Vertex positions.
    pub vertices: Vec<Vector3<f64>>,
    /// Triangles as indices into `vertices`, counter-clockwise seen from outside.
    pub triangles: Vec<[usize; 3]>,
}

impl TriangleMesh {
    /// Scales, then translates every vertex.
    pub fn transform(&mut self, scale: f64, offset: Vector3<f64>) {
        for v in &mut self.vertices {
            *v = *v * scale + offset;
        }
    }

    fn check_nonempty(self, format: &'static str) -> Result<Self, CoreError> {
        if self.triangles.is_empty() {
            Err(CoreError::Mesh { format, line: 0, reason: "no triangles".into() })
        } else {
            Ok(self)
        }
    }
}

/// Parses a Wavefront OBJ: `v x y z` and `f a b c ...` lines (indices may be
/// `v/vt/vn` and negative); polygons are fan-triangulated; other statements
/// are ignored.
pub fn parse_obj(text: &str) -> Result<TriangleMesh, CoreError> {
    let err = |line: usize, reason: String| CoreError::Mesh { format: "obj", line, reason };
    let mut mesh = TriangleMesh::default();
    for (n, raw) in text.lines().enumerate() {
        let line_no = n + 1;
        let line = raw.split('#').next().unwrap_or("").trim();
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => {
                let mut c = [0.0; 3];
                for slot in &mut c {
                    let w = words.next().ok_or_else(|| err(line_no, "a vertex needs 3 coordinates".into()))?;
                    *slot = w.parse::<f64>().map_err(|_| err(line_no, format!("bad coordinate {w:?}")))?;
                    if !slot.is_finite() {
                        return Err(err(line_no, format!("non-finite coordinate {w:?}")));
                    }
                }
                mesh.vertices.push(Vector3::new(c[0], c[1], c[2]));
            }
            Some("f") => {
                let mut idx = Vec::new();
                for w in words {
                    let first = w.split('/').next().unwrap_or("");
                    let i: i64 = first.parse().map_err(|_| err(line_no, format!("bad vertex index {w:?}")))?;
                    let nv = mesh.vertices.len() as i64;
                    let resolved = if i > 0 { i - 1 } else { nv + i };
                    if i == 0 || resolved < 0 || resolved >= nv {
                        return Err(err(line_no, format!("vertex index {i} out of range 1..={nv}")));
                    }
                    idx.push(resolved as usize);
                }
                if idx.len() < 3 {
                    return Err(err(line_no, format!("a face needs 3 vertices, got {}", idx.len())));
                }
                for k in 1..idx.len() - 1 {
                    mesh.triangles.push([idx[0], idx[k], idx[k + 1]]);
                }
            }
            _ => {}
        }
    }
    mesh.check_nonempty("obj")
}

/// Parses an STL file, binary or ASCII (detected from its size and header).
pub fn parse_stl(bytes: &[u8]) -> Result<TriangleMesh, CoreError> {
    if bytes.len() >= 84 {
        let count = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        if count.checked_mul(50).and_then(|b| b.checked_add(84)) == Some(bytes.len()) {
            return parse_stl_binary(bytes, count);
        }
    }
    let text = std::str::from_utf8(bytes).map_err(|_| CoreError::Mesh {
        format: "stl",
        line: 0,
        reason: "neither a binary STL (size does not match its triangle count) nor ASCII text".into(),
    })?;
    if !text.trim_start().starts_with("solid") {
        return Err(CoreError::Mesh { format: "stl", line: 1, reason: "an ASCII STL must start with 'solid'".into() });
    }
    parse_stl_ascii(text)
}

fn parse_stl_binary(bytes: &[u8], count: usize) -> Result<TriangleMesh, CoreError> {
    let mut mesh = TriangleMesh::default();
    for t in 0..count {
        let base = 84 + 50 * t + 12; // skip the facet normal
        let mut tri = [0usize; 3];
        for (k, slot) in tri.iter_mut().enumerate() {
            let mut c = [0.0f64; 3];
            for (a, ca) in c.iter_mut().enumerate() {
                let o = base + 12 * k + 4 * a;
                let v = f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]);
                if !v.is_finite() {
                    return Err(CoreError::Mesh {
                        format: "stl",
                        line: t + 1,
                        reason: "non-finite vertex coordinate".into(),
                    });
                }
                *ca = v as f64;
            }
            *slot = mesh.vertices.len();
            mesh.vertices.push(Vector3::new(c[0], c[1], c[2]));
        }
        mesh.triangles.push(tri);
    }
    mesh.check_nonempty("stl")
}

fn parse_stl_ascii(text: &str) -> Result<TriangleMesh, CoreError> {
    let err = |line: usize, reason: String| CoreError::Mesh { format: "stl", line, reason };
    let mut mesh = TriangleMesh::default();
    let mut pending: Vec<usize> = Vec::new();
    let mut in_loop = false;
    for (n, raw) in text.lines().enumerate() {
        let line_no = n + 1;
        let mut words = raw.split_whitespace();
        match words.next() {
            Some("outer") => {
                if in_loop {
                    return Err(err(line_no, "nested 'outer loop'".into()));
                }
                in_loop = true;
                pending.clear();
            }
            Some("vertex") => {
                if !in_loop {
                    return Err(err(line_no, "'vertex' outside 'outer loop'".into()));
                }
                let mut c = [0.0; 3];
                for slot in &mut c {
                    let w = words.next().ok_or_else(|| err(line_no, "a vertex needs 3 coordinates".into()))?;
                    *slot = w.parse::<f64>().map_err(|_| err(line_no, format!("bad coordinate {w:?}")))?;
                    if !slot.is_finite() {
                        return Err(err(line_no, format!("non-finite coordinate {w:?}")));
                    }
                }
                pending.push(mesh.vertices.len());
                mesh.vertices.push(Vector3::new(c[0], c[1], c[2]));
            }
            Some("endloop") => {
                if pending.len() != 3 {
                    return Err(err(line_no, format!("a facet needs 3 vertices, got {}", pending.len())));
                }
                mesh.triangles.push([pending[0], pending[1], pending[2]]);
                in_loop = false;
            }
            _ => {}
        }
    }
    if in_loop {
        return Err(err(text.lines().count(), "unterminated 'outer loop'".into()));
    }
    mesh.check_nonempty("stl")
}

#[cfg(test)]
mod tests {
    use super::*;

    const CUBE_OBJ: &str = "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\nf -4/1 -2/2 -1/3\n";

    #[test]
    fn obj_quads_are_fan_triangulated_and_negative_indices_resolve() {
        let m = parse_obj(CUBE_OBJ).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [0, 2, 3]]);
    }

    #[test]
    fn malformed_obj_names_the_line() {
        let e = parse_obj("v 0 0 0\nv 1 0\n").unwrap_err();
        assert!(matches!(e, CoreError::Mesh { line: 2, .. }), "{e}");
        let e = parse_obj("v 0 0 0\nf 1 2 3\n").unwrap_err();
        assert!(matches!(e, CoreError::Mesh { line: 2, .. }), "{e}");
        assert!(parse_obj("# nothing\n").is_err());
    }

    #[test]
    fn stl_ascii_and_binary_agree() {
        let ascii = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid t\n";
        let a = parse_stl(ascii.as_bytes()).unwrap();
        let mut bin = vec![0u8; 80];
        bin.extend(1u32.to_le_bytes());
        bin.extend([0u8; 12]);
        for v in [[0f32, 0., 0.], [1., 0., 0.], [0., 1., 0.]] {
            for c in v {
                bin.extend(c.to_le_bytes());
            }
        }
        bin.extend([0u8; 2]);
        let b = parse_stl(&bin).unwrap();
        assert_eq!(a.vertices, b.vertices);
        assert_eq!(a.triangles, b.triangles);
    }

    #[test]
    fn malformed_stl_is_an_error() {
        assert!(parse_stl(b"\xff\xfe garbage").is_err());
        assert!(parse_stl(b"solid x\nouter loop\nvertex 0 0 0\nendloop\n").is_err());
        assert!(parse_stl(b"solid x\nouter loop\nvertex 0 0 nan\n").is_err());
    }
}
