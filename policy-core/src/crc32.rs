//! CRC-32/ISO-HDLC (the zlib/PNG CRC), table-driven, table built at compile time.
//!
//! Written here rather than taken from a crate to keep the dependency list to the four the
//! firmware authors agreed to; export encodes with the `crc` crate, so the two
//! implementations check each other on every golden blob.

const POLY: u32 = 0xEDB8_8320; // reflected 0x04C11DB7

const TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 { POLY ^ (c >> 1) } else { c >> 1 };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

/// CRC-32/ISO-HDLC of `bytes` (init `0xFFFFFFFF`, reflected, final xor `0xFFFFFFFF`).
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc = TABLE[((crc ^ u32::from(b)) & 0xFF) as usize] ^ (crc >> 8);
    }
    !crc
}

#[cfg(test)]
mod tests {
    use super::crc32;

    #[test]
    fn matches_published_check_values() {
        // (input, CRC) pairs from the CRC catalogue and zlib.
        let vectors: [(&[u8], u32); 4] = [
            (b"", 0x0000_0000),
            (b"123456789", 0xCBF4_3926),
            (b"a", 0xE8B7_BE43),
            (b"The quick brown fox jumps over the lazy dog", 0x414F_A339),
        ];
        for (input, want) in vectors {
            assert_eq!(crc32(input), want, "{input:?}");
        }
    }
}
