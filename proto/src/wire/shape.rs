//! The checked conversions between the wire's flat arrays and the files' rows: every size
//! from the wire is checked before anything is allocated from it.

use crate::files::Rows;

/// A flat array whose length does not match the sizes that come with it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ShapeError {
    #[error("{field} has {got} numbers but {expected} were expected")]
    Length {
        field: String,
        got: usize,
        expected: usize,
    },
    #[error("{field} row {row} has {got} entries but {expected} were expected")]
    Ragged {
        field: String,
        row: usize,
        got: usize,
        expected: usize,
    },
    #[error("{field}: {got} is too large")]
    TooLarge { field: &'static str, got: u64 },
    #[error("{field}: the sizes {sizes:?} multiply past the addressable range")]
    Overflow { field: String, sizes: Vec<usize> },
}

/// Refuses a flat array of `got` numbers where `expected` belong.
pub(super) fn check_length(field: &str, got: usize, expected: usize) -> Result<(), ShapeError> {
    if got != expected {
        return Err(ShapeError::Length {
            field: field.to_string(),
            got,
            expected,
        });
    }
    Ok(())
}

/// The product of sizes that came from the wire, checked (K*P*V*V can overflow).
pub(super) fn product(field: &str, sizes: &[usize]) -> Result<usize, ShapeError> {
    sizes
        .iter()
        .try_fold(1usize, |acc, &s| acc.checked_mul(s))
        .ok_or_else(|| ShapeError::Overflow {
            field: field.to_string(),
            sizes: sizes.to_vec(),
        })
}

pub(super) fn flatten(
    field: &str,
    rows: &[Vec<f64>],
    width: usize,
) -> Result<Vec<f64>, ShapeError> {
    let mut out = Vec::with_capacity(rows.len() * width);
    for (row, r) in rows.iter().enumerate() {
        if r.len() != width {
            return Err(ShapeError::Ragged {
                field: field.to_string(),
                row,
                got: r.len(),
                expected: width,
            });
        }
        out.extend_from_slice(r);
    }
    Ok(out)
}

pub(super) fn unflatten(
    field: &str,
    flat: &[f64],
    rows: usize,
    width: usize,
) -> Result<Vec<Vec<f64>>, ShapeError> {
    let expected = product(field, &[rows, width])?;
    if flat.len() != expected || (width == 0 && rows != 0) {
        return Err(ShapeError::Length {
            field: field.to_string(),
            got: flat.len(),
            expected,
        });
    }
    Ok(flat.chunks(width.max(1)).map(<[f64]>::to_vec).collect())
}

/// Sizes from the wire that must fit in memory before anything is allocated from them.
pub(super) fn size(field: &'static str, v: u64) -> Result<usize, ShapeError> {
    if v > u32::MAX as u64 {
        return Err(ShapeError::TooLarge { field, got: v });
    }
    Ok(v as usize)
}

pub(super) fn flatten_all<'a>(
    field: &str,
    rows: impl IntoIterator<Item = &'a Vec<Vec<f64>>>,
    width: usize,
) -> Result<Vec<f64>, ShapeError> {
    let mut out = Vec::new();
    for r in rows {
        out.extend(flatten(field, r, width)?);
    }
    Ok(out)
}

pub(super) fn matrices(
    field: &str,
    flat: &[f64],
    n: usize,
    d: usize,
) -> Result<Vec<Vec<Vec<f64>>>, ShapeError> {
    unflatten(field, flat, product(field, &[n, d])?, d)
        .map(|rows| rows.chunks(d.max(1)).map(<[_]>::to_vec).collect())
}

/// `n` blocks of `rows` x `width`, row-major (`n` already checked against a decoded array, so
/// that it is bounded by the payload).
pub(super) fn blocks(
    field: &str,
    flat: &[f64],
    n: usize,
    rows: usize,
    width: usize,
) -> Result<Vec<Rows>, ShapeError> {
    let all = unflatten(field, flat, product(field, &[n, rows])?, width)?;
    if rows == 0 {
        return Ok(vec![Vec::new(); n]);
    }
    Ok(all.chunks(rows).map(<[_]>::to_vec).collect())
}
