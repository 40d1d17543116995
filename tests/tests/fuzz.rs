//! Bounded-time fuzzing of every input parser: the pipeline configuration, every
//! message validator of the contract (arbitrary header and payload bytes), the
//! MOTChallenge reader, the image decoder of the image-folder source and the
//! input contract a classification model carries in its metadata.
//!
//! Each target first replays its committed corpus (`tests/corpus/<target>/`, where
//! inputs that once crashed are kept as regression cases), then mutates it
//! (byte flips, insertions, deletions, splices) with a fixed seed for
//! `SKYWATCH_FUZZ_SECONDS` seconds (default 2). A panic fails the test and writes
//! the input to `target/fuzz-crashes/<target>/` so it can join the corpus.
//! (`cargo fuzz` needs a nightly toolchain, which this project's machines do not
//! have; this harness runs on the stable one in CI.)

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::time::{Duration, Instant};

use skywatch_contract::{
    validate_class, validate_frame, validate_global, validate_snapshot, validate_tracks,
    ClassResult, FrameHeader, GlobalTrackBatch, SnapshotHeader, TrackBatch,
};
use skywatch_e2e::repo_root;

struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn budget() -> Duration {
    let s: f64 = std::env::var("SKYWATCH_FUZZ_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(2.0);
    Duration::from_secs_f64(s)
}

fn corpus(target: &str) -> Vec<Vec<u8>> {
    let dir = repo_root().join("tests").join("corpus").join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .map(|rd| rd.flatten().map(|e| e.path()).collect())
        .unwrap_or_default();
    files.sort();
    files.iter().filter_map(|f| std::fs::read(f).ok()).collect()
}

fn mutate(rng: &mut Rng, seeds: &[Vec<u8>], out: &mut Vec<u8>) {
    out.clear();
    out.extend_from_slice(&seeds[rng.below(seeds.len())]);
    for _ in 0..1 + rng.below(8) {
        match rng.below(6) {
            0 if !out.is_empty() => {
                let i = rng.below(out.len());
                out[i] ^= 1 << rng.below(8);
            }
            1 => {
                let i = rng.below(out.len() + 1);
                out.insert(i, rng.next() as u8);
            }
            2 if !out.is_empty() => {
                let i = rng.below(out.len());
                let n = rng.below(16).min(out.len() - i);
                out.drain(i..i + n);
            }
            3 => {
                // Splice a piece of another seed.
                let other = &seeds[rng.below(seeds.len())];
                if !other.is_empty() {
                    let a = rng.below(other.len());
                    let b = (a + rng.below(64)).min(other.len());
                    let at = rng.below(out.len() + 1);
                    let piece: Vec<u8> = other[a..b].to_vec();
                    out.splice(at..at, piece);
                }
            }
            4 if !out.is_empty() => {
                // Interesting values.
                let i = rng.below(out.len());
                out[i] = [0u8, 0xFF, b'-', b'9', b'"', b'[', b'\n', b','][rng.below(8)];
            }
            _ => {
                let i = rng.below(out.len() + 1);
                let n = rng.below(8);
                for _ in 0..n {
                    out.insert(i, rng.next() as u8);
                }
            }
        }
    }
}

/// Replays the corpus, then mutates it for the time budget; panics name the input.
fn fuzz(target: &str, seeds: Vec<Vec<u8>>, mut f: impl FnMut(&[u8])) -> usize {
    assert!(!seeds.is_empty(), "empty corpus for {target}");
    let mut check = |input: &[u8]| {
        if catch_unwind(AssertUnwindSafe(|| f(input))).is_err() {
            let dir = repo_root().join("target").join("fuzz-crashes").join(target);
            let _ = std::fs::create_dir_all(&dir);
            let path = dir.join(format!("crash-{}", input.len()));
            let _ = std::fs::write(&path, input);
            panic!(
                "{target}: input {} panicked (saved to {})",
                String::from_utf8_lossy(input),
                path.display()
            );
        }
    };
    for s in &seeds {
        check(s);
    }
    let mut rng = Rng(0x5EED ^ target.len() as u64);
    let mut input = Vec::new();
    let t0 = Instant::now();
    let mut n = 0;
    while t0.elapsed() < budget() {
        mutate(&mut rng, &seeds, &mut input);
        check(&input);
        n += 1;
    }
    n
}

#[test]
fn config_parser_never_panics_on_mutated_configurations() {
    let n = fuzz("config", corpus("config"), |b| {
        let _ =
            skywatch_config::PipelineConfig::from_toml(&String::from_utf8_lossy(b), "fuzz.toml");
    });
    assert!(n > 100);
}

#[test]
fn mot_reader_never_panics_on_mutated_files() {
    let n = fuzz("mot", corpus("mot"), |b| {
        let _ = skywatch_eval::parse_mot(&String::from_utf8_lossy(b), "fuzz.txt", true);
        let _ = skywatch_eval::parse_mot(&String::from_utf8_lossy(b), "fuzz.txt", false);
    });
    assert!(n > 100);
}

#[test]
fn image_decoder_never_panics_nor_allocates_without_bound_on_mutated_images() {
    let n = fuzz("image", corpus("image"), |b| {
        if let Ok(img) = skywatch_media::decode_gray(b) {
            assert!(img.width() <= 8192 && img.height() <= 8192);
        }
    });
    assert!(n > 20);
}

fn read_as<T: Copy>(bytes: &[u8]) -> T {
    let mut buf = vec![0u8; std::mem::size_of::<T>()];
    for (i, b) in buf.iter_mut().enumerate() {
        *b = bytes.get(i % bytes.len().max(1)).copied().unwrap_or(0);
    }
    // SAFETY: every message type is plain old data (integers and floats, repr(C)):
    // any bit pattern is a value; read_unaligned copes with the buffer's alignment.
    unsafe { std::ptr::read_unaligned(buf.as_ptr() as *const T) }
}

#[test]
fn message_validators_never_panic_on_arbitrary_headers_and_payloads() {
    let mut seeds = vec![Vec::new(); 4];
    // Seeds: valid headers of each kind as bytes.
    let frame = FrameHeader::gray8(1, 64, 48, 7, 100, 200);
    seeds[0] = unsafe {
        std::slice::from_raw_parts(
            &frame as *const FrameHeader as *const u8,
            std::mem::size_of::<FrameHeader>(),
        )
    }
    .to_vec();
    seeds[1] = vec![0u8; 64];
    seeds[2] = (0..=255u8).collect();
    seeds[3] = vec![0xFF; 96];
    let n = fuzz("messages", seeds, |b| {
        let h: FrameHeader = read_as(b);
        let payload_len = (b.len() * 97) % 20_000;
        let payload = vec![0u8; payload_len];
        if let Ok(f) = validate_frame(&h, &payload) {
            // A validated frame's rows are all inside the payload.
            let _ = f.row(f.height() - 1);
        }
        let mut tb: TrackBatch = read_as(b);
        tb.count %= 200;
        let _ = validate_tracks(&tb);
        let sh: SnapshotHeader = read_as(b);
        let _ = validate_snapshot(&sh, &payload);
        let cr: ClassResult = read_as(b);
        let _ = validate_class(&cr);
        let mut gb: GlobalTrackBatch = read_as(b);
        gb.count %= 200;
        let _ = validate_global(&gb);
    });
    assert!(n > 100);
}

#[test]
fn model_contract_parser_never_panics_and_what_it_accepts_preprocesses_safely() {
    let n = fuzz("model_contract", corpus("model_contract"), |b| {
        if let Ok(spec) =
            skywatch_classify::ModelSpec::from_json("fuzz.onnx", &String::from_utf8_lossy(b))
        {
            // An accepted contract is usable: its class map is complete and a crop
            // pre-processes into exactly its input length.
            assert!(spec.class_map("fuzz.onnx").is_ok());
            let mut out = vec![0.0f32; spec.input_len()];
            assert!(skywatch_classify::preprocess(
                &[7u8; 12], 4, 3, &spec, &mut out
            ));
        }
    });
    assert!(n > 100);
}
