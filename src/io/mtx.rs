//! Matrix Market files (NIST's coordinate format) of KKT systems, read and written by `sprs`.
//!
//! Symmetric matrices are written as the spec requires: header `%%MatrixMarket matrix
//! coordinate real symmetric` and only the entries on or below the diagonal (`row >= col`),
//! 1-based. (`sprs`'s own symmetric writer keeps the upper triangle instead, so the entries
//! are written by its general writer and the header's symmetry field is set here.) Vectors
//! and unsymmetric matrices are `coordinate real general`; a vector is an `n x 1` matrix with
//! every entry listed, zeros included, so that it reads back whole. Values are printed by
//! Rust's shortest round-trip formatting: every file reads back bit for bit.

use std::io::Write;
use std::path::Path;

use sprs::TriMat;

/// Why a Matrix Market file could not be written or read.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MtxError {
    /// The file could not be written or read.
    #[error("{path}: {message}")]
    Io {
        /// The file.
        path: String,
        /// What the system (or the reader) said.
        message: String,
    },
    /// A value to write is NaN or infinite (Matrix Market has no spelling for it).
    #[error("{path}: entry ({row}, {col}) is {value}, which Matrix Market cannot hold")]
    NonFinite {
        /// The file.
        path: String,
        /// 1-based row.
        row: usize,
        /// 1-based column.
        col: usize,
        /// The value.
        value: f64,
    },
    /// An entry is outside the matrix.
    #[error("{path}: entry ({row}, {col}) lies outside the {rows} x {cols} matrix")]
    OutOfRange {
        /// The file.
        path: String,
        /// 1-based row.
        row: usize,
        /// 1-based column.
        col: usize,
        /// Rows.
        rows: usize,
        /// Columns.
        cols: usize,
    },
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> MtxError {
    MtxError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// Write through `sprs`'s general writer, with `symmetry` in the header and `comments`
/// (each written as a `% ` line) after it.
fn write(
    path: &Path,
    (rows, cols): (usize, usize),
    entries: &[(usize, usize, f64)],
    symmetry: &str,
    comments: &[String],
) -> Result<(), MtxError> {
    let mut tri = TriMat::<f64>::with_capacity((rows, cols), entries.len());
    for &(i, j, v) in entries {
        if i >= rows || j >= cols {
            return Err(MtxError::OutOfRange {
                path: path.display().to_string(),
                row: i + 1,
                col: j + 1,
                rows,
                cols,
            });
        }
        if !v.is_finite() {
            return Err(MtxError::NonFinite {
                path: path.display().to_string(),
                row: i + 1,
                col: j + 1,
                value: v,
            });
        }
        tri.add_triplet(i, j, v);
    }
    let mut body = Vec::new();
    sprs::io::write_matrix_market_to_bufwrite(&mut body, &tri).map_err(|e| io_err(path, e))?;
    // sprs writes "%%MatrixMarket matrix coordinate real general\n% written by sprs\n...".
    let text = String::from_utf8(body).map_err(|e| io_err(path, e))?;
    let rest = text.split_once('\n').map_or("", |(_, r)| r);
    let mut out = format!("%%MatrixMarket matrix coordinate real {symmetry}\n");
    for c in comments {
        for line in c.lines() {
            out.push_str("% ");
            out.push_str(line);
            out.push('\n');
        }
    }
    out.push_str(rest);
    let mut f = std::fs::File::create(path).map_err(|e| io_err(path, e))?;
    f.write_all(out.as_bytes()).map_err(|e| io_err(path, e))
}

/// Write a symmetric matrix given by its upper triangle (`(row, col, value)`, `row <= col`,
/// 0-based, each position once) as a spec-conforming symmetric file (lower triangle stored).
pub fn write_symmetric(
    path: &Path,
    dim: usize,
    upper: &[(usize, usize, f64)],
    comments: &[String],
) -> Result<(), MtxError> {
    let mut lower: Vec<(usize, usize, f64)> = upper.iter().map(|&(i, j, v)| (j, i, v)).collect();
    // Column by column, rows ascending, as readers that stream columns prefer.
    lower.sort_unstable_by_key(|&(i, j, _)| (j, i));
    write(path, (dim, dim), &lower, "symmetric", comments)
}

/// Write a general (unsymmetric) matrix given as entries `(row, col, value)`, 0-based.
pub fn write_general(
    path: &Path,
    shape: (usize, usize),
    entries: &[(usize, usize, f64)],
    comments: &[String],
) -> Result<(), MtxError> {
    write(path, shape, entries, "general", comments)
}

/// Write a vector as an `n x 1` general coordinate matrix listing every entry.
pub fn write_vector(path: &Path, v: &[f64], comments: &[String]) -> Result<(), MtxError> {
    let entries: Vec<(usize, usize, f64)> = v.iter().enumerate().map(|(i, &x)| (i, 0, x)).collect();
    write(path, (v.len(), 1), &entries, "general", comments)
}

/// Read a Matrix Market coordinate file with `sprs` (a symmetric file comes back with both
/// triangles).
pub fn read(path: &Path) -> Result<TriMat<f64>, MtxError> {
    sprs::io::read_matrix_market::<f64, usize, _>(path).map_err(|e| io_err(path, e))
}

/// Read a vector written by [`write_vector`] (an `n x 1` file; missing entries are zero).
pub fn read_vector(path: &Path) -> Result<Vec<f64>, MtxError> {
    let tri = read(path)?;
    if tri.cols() != 1 {
        return Err(io_err(
            path,
            format!("a vector file has one column, this one has {}", tri.cols()),
        ));
    }
    // Assigned, not summed into zeros: 0.0 + -0.0 would lose a negative zero's sign.
    let mut v = vec![0.0; tri.rows()];
    let mut seen = vec![false; tri.rows()];
    for (x, (i, _)) in tri.triplet_iter() {
        v[i] = if seen[i] { v[i] + *x } else { *x };
        seen[i] = true;
    }
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("olivar-mtx-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        d.join(name)
    }

    #[test]
    fn symmetric_file_follows_the_spec_and_reads_back_bit_exact() {
        let upper = vec![
            (0, 0, 0.1 + 0.2),
            (0, 2, -1.0 / 3.0),
            (1, 1, 1e-300),
            (1, 2, 6.02214076e23),
            (2, 2, -0.0),
        ];
        let p = tmp("sym.mtx");
        write_symmetric(&p, 3, &upper, &["olivar test".into()]).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        let mut lines = text.lines();
        assert_eq!(
            lines.next(),
            Some("%%MatrixMarket matrix coordinate real symmetric")
        );
        assert_eq!(lines.next(), Some("% olivar test"));
        let data: Vec<&str> = lines.filter(|l| !l.starts_with('%')).collect();
        assert_eq!(data[0], "3 3 5");
        for l in &data[1..] {
            let f: Vec<&str> = l.split_whitespace().collect();
            let (i, j): (usize, usize) = (f[0].parse().unwrap(), f[1].parse().unwrap());
            assert!(i >= j && j >= 1, "not lower triangle: {l}");
        }
        let back = read(&p).unwrap().to_csc::<usize>();
        assert_eq!(back.nnz(), 7);
        for &(i, j, v) in &upper {
            for (a, b) in [(i, j), (j, i)] {
                assert_eq!(back.get(a, b).map(|x| x.to_bits()), Some(v.to_bits()));
            }
        }
    }

    #[test]
    fn vector_reads_back_whole_with_zeros() {
        let v = vec![0.0, std::f64::consts::PI, -2.5e-17, -0.0];
        let p = tmp("v.mtx");
        write_vector(&p, &v, &[]).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with("%%MatrixMarket matrix coordinate real general\n"));
        let back = read_vector(&p).unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back), bits(&v));
    }

    #[test]
    fn non_finite_values_and_unwritable_paths_are_errors() {
        let p = tmp("bad.mtx");
        let e = write_vector(&p, &[1.0, f64::NAN], &[]).unwrap_err();
        assert!(e.to_string().contains("entry (2, 1)"), "{e}");
        let e = write_vector(Path::new("/nonexistent-dir/x.mtx"), &[1.0], &[]).unwrap_err();
        assert!(e.to_string().contains("/nonexistent-dir/x.mtx"), "{e}");
    }
}
