//! One rule for sizes: every count, dimension and product that comes from a
//! file, an argument or a C caller is multiplied with overflow checks and its
//! memory estimate is compared with one process-wide limit *before* anything
//! is allocated.
//!
//! The limit is [`DEFAULT_MEMORY_LIMIT`] unless the environment variable
//! `VOXKIN_MEMORY_LIMIT` (bytes, or with a `K`, `M`, `G` or `T` suffix) or
//! [`set_memory_limit`] (the CLI's `--memory-limit`, the C ABI's
//! `voxkin_set_memory_limit`) says otherwise.

use std::sync::atomic::{AtomicU64, Ordering};

/// The default limit on one estimated allocation: 8 GiB.
pub const DEFAULT_MEMORY_LIMIT: u64 = 8 << 30;

/// Most worker threads a caller may ask for.
pub const MAX_THREADS: usize = 256;

/// 0 = not set: read the environment, then fall back to the default.
static LIMIT: AtomicU64 = AtomicU64::new(0);

/// A size that failed the rule.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LimitError {
    /// The product of the sizes does not fit in 64 bits.
    #[error("{what}: the size overflows (the numbers given are too large)")]
    Overflow {
        /// What was being sized.
        what: String,
    },
    /// The estimate is over the limit.
    #[error("{what} would need about {}, more than the memory limit of {} (set VOXKIN_MEMORY_LIMIT or --memory-limit to change it)", bytes_text(*.bytes), bytes_text(*.limit))]
    TooLarge {
        /// What was being sized.
        what: String,
        /// The estimate in bytes.
        bytes: u64,
        /// The limit in bytes.
        limit: u64,
    },
}

/// The memory limit now in force, in bytes.
pub fn memory_limit() -> u64 {
    match LIMIT.load(Ordering::Relaxed) {
        0 => std::env::var("VOXKIN_MEMORY_LIMIT")
            .ok()
            .and_then(|s| parse_bytes(&s).ok())
            .unwrap_or(DEFAULT_MEMORY_LIMIT),
        n => n,
    }
}

/// Sets the process-wide memory limit (bytes, > 0).
pub fn set_memory_limit(bytes: u64) {
    LIMIT.store(bytes.max(1), Ordering::Relaxed);
}

/// Parses `1048576`, `512M`, `8G`, `1.5T` (binary multiples) into bytes.
pub fn parse_bytes(s: &str) -> Result<u64, String> {
    let t = s.trim();
    let (digits, mult) = match t.char_indices().last() {
        Some((i, c)) if c.is_ascii_alphabetic() => {
            let m: u64 = match c.to_ascii_uppercase() {
                'K' => 1 << 10,
                'M' => 1 << 20,
                'G' => 1 << 30,
                'T' => 1 << 40,
                'B' => 1,
                _ => return Err(format!("'{}': unknown size suffix", crate::text::escape(s))),
            };
            (&t[..i], m)
        }
        _ => (t, 1),
    };
    let v: f64 = digits.trim().parse().map_err(|_| {
        format!(
            "'{}' is not a size such as 512M or 8G",
            crate::text::escape(s)
        )
    })?;
    let bytes = v * mult as f64;
    if !(bytes.is_finite() && bytes >= 1.0 && bytes < u64::MAX as f64) {
        return Err(format!(
            "'{}' is not a size such as 512M or 8G",
            crate::text::escape(s)
        ));
    }
    Ok(bytes as u64)
}

/// `bytes` as `1.5 GiB`.
pub fn bytes_text(bytes: u64) -> String {
    const UNITS: [&str; 5] = ["bytes", "KiB", "MiB", "GiB", "TiB"];
    let mut v = bytes as f64;
    let mut u = 0;
    while v >= 1024.0 && u + 1 < UNITS.len() {
        v /= 1024.0;
        u += 1;
    }
    if u == 0 {
        format!("{bytes} bytes")
    } else {
        format!(
            "{} {}",
            crate::text::num((v * 10.0).round() / 10.0),
            UNITS[u]
        )
    }
}

/// The product of `factors` (e.g. cells × bytes per cell × copies), checked
/// for overflow and against the memory limit. Returns the estimate in bytes.
pub fn check(what: &str, factors: &[u64]) -> Result<u64, LimitError> {
    let bytes = factors
        .iter()
        .try_fold(1u64, |acc, &f| acc.checked_mul(f))
        .ok_or_else(|| LimitError::Overflow { what: what.into() })?;
    let limit = memory_limit();
    if bytes > limit {
        return Err(LimitError::TooLarge {
            what: what.into(),
            bytes,
            limit,
        });
    }
    Ok(bytes)
}

/// A worker-thread count from an argument: 0 means all cores; more than
/// [`MAX_THREADS`] is refused.
pub fn check_threads(n: usize) -> Result<usize, String> {
    if n > MAX_THREADS {
        return Err(format!(
            "{n} threads is more than the limit of {MAX_THREADS}; use 0 for one per core"
        ));
    }
    Ok(n)
}

/// A `Vec` with room for `n` items, or an error instead of an abort when the
/// allocator refuses (the C ABI must not take its host down).
pub fn try_vec<T>(what: &str, n: usize) -> Result<Vec<T>, LimitError> {
    check(what, &[n as u64, std::mem::size_of::<T>().max(1) as u64])?;
    let mut v = Vec::new();
    v.try_reserve_exact(n).map_err(|_| LimitError::TooLarge {
        what: what.into(),
        bytes: (n as u64).saturating_mul(std::mem::size_of::<T>() as u64),
        limit: memory_limit(),
    })?;
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_parse_with_binary_suffixes() {
        assert_eq!(parse_bytes("8G").unwrap(), 8 << 30);
        assert_eq!(parse_bytes("512m").unwrap(), 512 << 20);
        assert_eq!(parse_bytes("1024").unwrap(), 1024);
        assert!(parse_bytes("-1G").is_err());
        assert!(parse_bytes("lots").is_err());
        assert!(parse_bytes("1e300T").is_err());
    }

    #[test]
    fn products_are_checked() {
        assert!(matches!(
            check("grid", &[u64::MAX, 2]),
            Err(LimitError::Overflow { .. })
        ));
        let e = check("grid", &[DEFAULT_MEMORY_LIMIT.max(memory_limit()), 2]).unwrap_err();
        let msg = e.to_string();
        assert!(
            msg.contains("grid would need about") && msg.contains("GiB"),
            "{msg}"
        );
        assert_eq!(check("small", &[10, 8]).unwrap(), 80);
        assert!(try_vec::<u8>("huge", usize::MAX).is_err());
        assert_eq!(try_vec::<u32>("some", 10).unwrap().capacity(), 10);
        assert!(check_threads(100_000).is_err());
        assert_eq!(bytes_text(3 << 30), "3 GiB");
    }
}
