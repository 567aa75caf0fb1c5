//! The host's clocks as every tactus process reads them: `CLOCK_MONOTONIC` stamps the
//! messages; Unix time (`CLOCK_REALTIME`) labels what people and files see.

/// `CLOCK_MONOTONIC` now \[ns\].
#[inline]
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid out-pointer; CLOCK_MONOTONIC always exists on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Unix time minus `CLOCK_MONOTONIC` \[ns\], read now: add it to a monotonic stamp to get the
/// wall-clock time a recording or a viewer shows.
pub fn unix_minus_monotonic_ns() -> i64 {
    let unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i64);
    unix - monotonic_ns() as i64
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_offset_puts_monotonic_stamps_on_the_wall_clock() {
        let offset = super::unix_minus_monotonic_ns();
        let unix = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as i64;
        let mapped = super::monotonic_ns() as i64 + offset;
        assert!((mapped - unix).abs() < 1_000_000_000, "{mapped} vs {unix}");
    }
}
