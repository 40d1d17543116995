//! Small deterministic generators (no dependency, same numbers on every machine).

/// SplitMix64.
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    /// The stream of `seed`.
    pub fn new(seed: u64) -> Self {
        Self(seed)
    }
    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        hash64(self.0)
    }
    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    /// Uniform integer in [lo, hi].
    pub fn int(&mut self, lo: i32, hi: i32) -> i32 {
        lo + (self.next_u64() % (hi - lo + 1) as u64) as i32
    }
    /// A fair coin.
    pub fn coin(&mut self) -> bool {
        self.next_u64() & 1 == 1
    }
}

/// Finaliser of SplitMix64: a good 64-bit mix.
pub fn hash64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Hash of a lattice point to [0, 1).
pub fn lattice(seed: u64, x: i64, y: i64) -> f64 {
    let h = hash64(
        seed ^ (x as u64).wrapping_mul(0x9E37_79B9) ^ (y as u64).wrapping_mul(0x85EB_CA6B) << 1,
    );
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in [0, 1) at `(x, y)` with lattice cell `cell`, periodic in
/// x with `period_cells` cells (0 = not periodic).
pub fn value_noise(seed: u64, x: f64, y: f64, cell: f64, period_cells: i64) -> f64 {
    let fx = x / cell;
    let fy = y / cell;
    let ix = fx.floor() as i64;
    let iy = fy.floor() as i64;
    let tx = fx - ix as f64;
    let ty = fy - iy as f64;
    let sx = tx * tx * (3.0 - 2.0 * tx);
    let sy = ty * ty * (3.0 - 2.0 * ty);
    let wrap = |i: i64| {
        if period_cells > 0 {
            i.rem_euclid(period_cells)
        } else {
            i
        }
    };
    let a = lattice(seed, wrap(ix), iy);
    let b = lattice(seed, wrap(ix + 1), iy);
    let c = lattice(seed, wrap(ix), iy + 1);
    let d = lattice(seed, wrap(ix + 1), iy + 1);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

/// Fractal sum of `octaves` value-noise layers, in [0, 1).
pub fn fbm(seed: u64, x: f64, y: f64, cell: f64, period_px: f64, octaves: u32) -> f64 {
    let mut sum = 0.0;
    let mut amp = 0.5;
    let mut norm = 0.0;
    let mut c = cell;
    for o in 0..octaves {
        let period_cells = if period_px > 0.0 {
            (period_px / c).round() as i64
        } else {
            0
        };
        sum += amp * value_noise(seed.wrapping_add(o as u64 * 7919), x, y, c, period_cells);
        norm += amp;
        amp *= 0.5;
        c *= 0.5;
    }
    sum / norm
}
