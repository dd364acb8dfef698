//! Seeds derived from an experiment or run seed, so that every random stream
//! is fixed by the seed alone, never by thread identity or time.

/// A seed for one purpose of one run, mixed from the experiment seed with
/// SplitMix64 so that neighbouring inputs give unrelated streams.
pub fn derive_seed(seed: u64, parts: &[u64]) -> u64 {
    parts
        .iter()
        .fold(splitmix(seed), |acc, &part| splitmix(acc ^ splitmix(part)))
}

fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
