//! Consistent Overhead Byte Stuffing, panic-free: the framing under every link frame.
//!
//! The encoding is byte for byte the one postcard's COBS flavour writes (a code byte per
//! block of at most 254 non-zero bytes, a final `0x00` terminator), so the wire format of
//! `PROTOCOL.md` is unchanged. It lives here because the COBS code postcard uses keeps
//! bounds-check panics the optimiser cannot remove, and a board image must link without
//! any panic path (`firmware/boards/mps2`, feature `panic-never`).

/// Why encoded bytes do not decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum CobsError {
    /// A code byte of zero, or a block running past the end of the input.
    Malformed,
    /// The output buffer is too small.
    Full,
}

/// Encodes `src` into `out` and appends the `0x00` terminator; returns the bytes written.
pub(crate) fn encode(src: &[u8], out: &mut [u8]) -> Result<usize, CobsError> {
    let mut code_at = 0usize;
    let mut n = 1usize; // next byte to write; byte 0 is the first block's code
    let mut code = 1u8;
    for &b in src {
        if b == 0 {
            *out.get_mut(code_at).ok_or(CobsError::Full)? = code;
            code_at = n;
            n += 1;
            code = 1;
            continue;
        }
        *out.get_mut(n).ok_or(CobsError::Full)? = b;
        n += 1;
        code += 1;
        if code == 0xFF {
            *out.get_mut(code_at).ok_or(CobsError::Full)? = code;
            code_at = n;
            n += 1;
            code = 1;
        }
    }
    *out.get_mut(code_at).ok_or(CobsError::Full)? = code;
    *out.get_mut(n).ok_or(CobsError::Full)? = 0;
    Ok(n + 1)
}

/// Decodes `src` (no terminator, no zero bytes) into `out`; returns the bytes written.
pub(crate) fn decode(src: &[u8], out: &mut [u8]) -> Result<usize, CobsError> {
    let (mut i, mut n) = (0usize, 0usize);
    while let Some(&code) = src.get(i) {
        if code == 0 {
            return Err(CobsError::Malformed);
        }
        let len = usize::from(code - 1);
        let block = src.get(i + 1..i + 1 + len).ok_or(CobsError::Malformed)?;
        if block.contains(&0) {
            return Err(CobsError::Malformed);
        }
        out.get_mut(n..n + len)
            .ok_or(CobsError::Full)?
            .copy_from_slice(block);
        n += len;
        i += 1 + len;
        if code != 0xFF && i < src.len() {
            *out.get_mut(n).ok_or(CobsError::Full)? = 0;
            n += 1;
        }
    }
    Ok(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Our encoding equals postcard's COBS flavour on inputs with every run length that
    /// matters (zeros anywhere, runs of 253, 254, 255 and more non-zero bytes), and decodes
    /// back.
    #[test]
    fn matches_postcard_and_round_trips() {
        for len in 0..700usize {
            for zero_every in [0usize, 1, 2, 7, 253, 254, 255, 300] {
                let src: [u8; 700] = core::array::from_fn(|i| {
                    if zero_every != 0 && i % zero_every == zero_every - 1 {
                        0
                    } else {
                        (i % 251 + 1) as u8
                    }
                });
                let src = &src[..len];
                let mut ours = [0u8; 800];
                let n = encode(src, &mut ours).unwrap();
                let mut theirs = [0u8; 800];
                let mut flavor = postcard::ser_flavors::Cobs::try_new(
                    postcard::ser_flavors::Slice::new(&mut theirs),
                )
                .unwrap();
                for &b in src {
                    postcard::ser_flavors::Flavor::try_push(&mut flavor, b).unwrap();
                }
                let theirs = postcard::ser_flavors::Flavor::finalize(flavor).unwrap();
                assert_eq!(&ours[..n], theirs, "len {len}, zero every {zero_every}");
                let mut back = [0u8; 800];
                let m = decode(&ours[..n - 1], &mut back).unwrap();
                assert_eq!(&back[..m], src);
            }
        }
    }

    #[test]
    fn malformed_input_is_refused() {
        let mut out = [0u8; 16];
        assert_eq!(decode(&[0x05, 1, 2], &mut out), Err(CobsError::Malformed));
        assert_eq!(
            decode(&[0x02, 1, 0, 1], &mut out),
            Err(CobsError::Malformed)
        );
        assert_eq!(decode(&[0x00], &mut out), Err(CobsError::Malformed));
        assert_eq!(decode(&[0x03, 1, 2], &mut [0u8; 1]), Err(CobsError::Full));
        assert_eq!(encode(&[1, 2, 3], &mut [0u8; 4]), Err(CobsError::Full));
    }
}
