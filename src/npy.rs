//! NumPy's `.npy` format for 2-D float arrays, for `walker export --mean-actions` (reading
//! observations recorded in Python and writing walker's actions back).
//!
//! Format 1.0–3.0: the magic `\x93NUMPY`, a version, the header's length (u16, or u32 from
//! 2.0), a Python-dict header `{'descr': '<f8', 'fortran_order': False, 'shape': (N, D), }`
//! padded with spaces to a multiple of 64 bytes and ending in `\n`, then the data.

use anyhow::{bail, Context};

/// Reads a C-order `<f4` or `<f8` array of shape `(n, d)`: the data as f64 and `(n, d)`.
pub(crate) fn read_2d(bytes: &[u8]) -> anyhow::Result<(Vec<f64>, usize, usize)> {
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        bail!("not a .npy file (no \\x93NUMPY magic)");
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        v => bail!(".npy version {v} is not supported"),
    };
    let header = bytes
        .get(start..start + hlen)
        .and_then(|h| std::str::from_utf8(h).ok())
        .context("truncated .npy header")?;
    let value = |key: &str| {
        let at = header.find(&format!("'{key}':"))? + key.len() + 3;
        Some(header[at..].trim_start())
    };
    let descr = value("descr").context(".npy header has no descr")?;
    let width = if descr.starts_with("'<f8'") {
        8
    } else if descr.starts_with("'<f4'") {
        4
    } else {
        bail!(".npy dtype must be float32 or float64 (<f4, <f8), not {descr:.6}")
    };
    if !value("fortran_order").is_some_and(|v| v.starts_with("False")) {
        bail!(".npy array must be in C order");
    }
    let shape = value("shape").context(".npy header has no shape")?;
    let dims: Vec<usize> = shape
        .trim_start_matches('(')
        .split(')')
        .next()
        .unwrap_or("")
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(str::parse)
        .collect::<Result<_, _>>()
        .context("malformed .npy shape")?;
    let [n, d] = dims[..] else {
        bail!(".npy array must be 2-D, not of shape {dims:?}")
    };
    let data = &bytes[start + hlen..];
    if data.len() != n * d * width {
        bail!(
            ".npy data holds {} bytes, shape ({n}, {d}) needs {}",
            data.len(),
            n * d * width
        );
    }
    let values = if width == 8 {
        data.chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().expect("8 bytes")))
            .collect()
    } else {
        data.chunks_exact(4)
            .map(|c| f64::from(f32::from_le_bytes(c.try_into().expect("4 bytes"))))
            .collect()
    };
    Ok((values, n, d))
}

/// A `<f8` C-order `(n, d)` array as .npy (format 1.0).
pub(crate) fn write_2d(data: &[f64], n: usize, d: usize) -> Vec<u8> {
    assert_eq!(data.len(), n * d, "npy::write_2d: shape");
    let mut header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': ({n}, {d}), }}");
    while (10 + header.len() + 1) % 64 != 0 {
        header.push(' ');
    }
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend(data.iter().flat_map(|x| x.to_le_bytes()));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trips_and_pads_to_64() {
        let data = [1.0, -2.5, 3.25, 4.0, 5.0, 6.0];
        let bytes = write_2d(&data, 2, 3);
        assert_eq!((bytes.len() - data.len() * 8) % 64, 0);
        assert_eq!(read_2d(&bytes).unwrap(), (data.to_vec(), 2, 3));
    }

    #[test]
    fn rejects_other_shapes_and_types() {
        let bytes = write_2d(&[1.0, 2.0], 1, 2);
        // Same-length edits of the header, so only the field under test changes.
        let edit = |from: &str, to: &str| {
            let (at, mut b) = (find(&bytes, from.as_bytes()), bytes.clone());
            b[at..at + to.len()].copy_from_slice(to.as_bytes());
            b
        };
        let err = |b: Vec<u8>| read_2d(&b).unwrap_err().to_string();
        assert!(err(edit("(1, 2),", "(1,1,2)")).contains("2-D"));
        assert!(err(edit("<f8", "<i8")).contains("float32 or float64"));
        assert!(err(edit("(1, 2)", "(1, 3)")).contains("needs 24"));
        assert!(err(b"not npy at all".to_vec()).contains("magic"));
    }

    fn find(hay: &[u8], needle: &[u8]) -> usize {
        hay.windows(needle.len())
            .position(|w| w == needle)
            .expect("present")
    }
}
