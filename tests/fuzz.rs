//! Fuzzing the parsers that read what a photographer or a tethering tool delivers (issue 9
//! point 11): capture.toml, station.toml, EXIF, the OpenEXR header, PNG masks and JPEG
//! brackets, each through swatch's real entry point (the function the station calls, on a
//! real file where it reads one).
//!
//! A seeded mutation loop on stable Rust rather than cargo-fuzz: cargo-fuzz needs a nightly
//! toolchain and its libFuzzer build on the test machine, which `make test` on a fresh Debian
//! box does not have (only the crate, PyPI and Debian registries are reachable), and proptest's
//! generators would know less about these formats than mutations of real files do. Each
//! target starts from its corpus `fuzz/corpus/<target>/` (every file there is also a
//! regression input), and mutates corpus entries (bit flips, interesting bytes and 32-bit
//! sizes, deletions, duplications, splices, truncation, TOML values) with a fixed seed, so a
//! failure is reproducible: `SWATCH_FUZZ_SEED` changes the seed, `SWATCH_FUZZ_SECONDS` the
//! time each target runs (8 s by default: six targets, under a minute in all).
//! A panic fails the test and leaves its input in `target/tmp/fuzz-findings/`; an abort (a
//! failed allocation) takes the test binary down, which fails `make test` too. Regenerate the
//! seed files with `cargo test --release --test tests fuzz::regenerate_corpus -- --ignored`.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn corpus_dir(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus").join(target)
}

/// xorshift64*: a small, seeded generator (reproducible runs, no dependency).
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

const INTERESTING_U32: [u32; 10] = [0, 1, 0x7f, 0x80, 0xff, 0xffff, 0x7fff_ffff, 0x8000_0000, 0xffff_ffff, 16385];
const TOML_VALUES: [&str; 16] = [
    "nan", "inf", "-inf", "-1", "0", "1e309", "18446744073709551616", "\"\"", "\"zero\"", "[]", "[1, 2]", "{}", "true",
    "[0, 0, 4294967295, 4294967295]", "\"../../etc/passwd\"", "-0.0",
];

/// One to four mutations of `input`, sometimes spliced with `other`.
fn mutate(rng: &mut Rng, input: &[u8], other: &[u8], text: bool, max_len: usize) -> Vec<u8> {
    let mut b = input.to_vec();
    for _ in 0..1 + rng.below(4) {
        let len = b.len();
        match rng.below(if text { 9 } else { 8 }) {
            0 if len > 0 => {
                let i = rng.below(len);
                b[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                b[i] = [0u8, 0xff, 0x7f, 0x80, b'\n', b'=', b'[', b'"'][rng.below(8)];
            }
            2 if len >= 4 => {
                let i = rng.below(len - 3);
                let v = INTERESTING_U32[rng.below(INTERESTING_U32.len())];
                let bytes = if rng.below(2) == 0 { v.to_le_bytes() } else { v.to_be_bytes() };
                b[i..i + 4].copy_from_slice(&bytes);
            }
            3 if len > 0 => {
                let i = rng.below(len);
                let n = 1 + rng.below((len - i).min(64));
                b.drain(i..i + n);
            }
            4 if len > 0 => {
                let i = rng.below(len);
                let n = 1 + rng.below((len - i).min(64));
                let chunk: Vec<u8> = b[i..i + n].to_vec();
                let at = rng.below(len);
                b.splice(at..at, chunk);
            }
            5 if !other.is_empty() => {
                let at = rng.below(len + 1);
                let from = rng.below(other.len());
                let n = 1 + rng.below((other.len() - from).min(256));
                b.truncate(at);
                b.extend_from_slice(&other[from..from + n]);
            }
            6 if len > 0 => b.truncate(rng.below(len)),
            7 => {
                let at = rng.below(len + 1);
                let n = 1 + rng.below(8);
                let bytes: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
                b.splice(at..at, bytes);
            }
            8 => {
                // A TOML value replaced: the text after the n-th '=' up to its line's end.
                let eqs: Vec<usize> = b.iter().enumerate().filter(|(_, &c)| c == b'=').map(|(i, _)| i).collect();
                if let Some(&eq) = eqs.get(rng.below(eqs.len())) {
                    let end = b[eq..].iter().position(|&c| c == b'\n').map_or(b.len(), |p| eq + p);
                    let v = format!(" {}", TOML_VALUES[rng.below(TOML_VALUES.len())]);
                    b.splice(eq + 1..end, v.into_bytes());
                }
            }
            _ => {}
        }
    }
    b.truncate(max_len);
    b
}

/// Runs `parse` on every corpus file of `target`, then on mutations for the time budget;
/// fails naming the saved input when one panics.
fn fuzz(target: &str, text: bool, max_len: usize, parse: impl Fn(&[u8])) {
    let corpus: Vec<Vec<u8>> = {
        let dir = corpus_dir(target);
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: the fuzz corpus is missing ({e})", dir.display()))
            .flatten()
            .map(|e| e.path())
            .collect();
        files.sort();
        files.iter().map(|p| std::fs::read(p).unwrap()).collect()
    };
    assert!(!corpus.is_empty(), "{target}: empty corpus");
    let seed: u64 = std::env::var("SWATCH_FUZZ_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(0x005e_ed0f_5a7c);
    let budget = Duration::from_secs_f64(std::env::var("SWATCH_FUZZ_SECONDS").ok().and_then(|v| v.parse().ok()).unwrap_or(8.0));
    let mut rng = Rng(seed ^ target.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, c| (h ^ c as u64).wrapping_mul(0x100_0000_01b3)) | 1);
    let findings = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fuzz-findings");
    let run = |input: &[u8], what: &str| {
        if catch_unwind(AssertUnwindSafe(|| parse(input))).is_err() {
            std::fs::create_dir_all(&findings).unwrap();
            let hash = input.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &c| (h ^ c as u64).wrapping_mul(0x100_0000_01b3));
            let path = findings.join(format!("{target}-{hash:016x}"));
            std::fs::write(&path, input).unwrap();
            panic!("{target}: {what} panicked; input saved as {} (seed {seed})", path.display());
        }
    };
    for (i, input) in corpus.iter().enumerate() {
        run(input, &format!("corpus file {i}"));
    }
    let t = Instant::now();
    let mut n = 0u64;
    while t.elapsed() < budget {
        let a = &corpus[rng.below(corpus.len())];
        let b = &corpus[rng.below(corpus.len())];
        let input = mutate(&mut rng, a, b, text, max_len);
        run(&input, &format!("mutation {n}"));
        n += 1;
    }
    println!("fuzz {target}: {} corpus files and {n} mutations in {:.1} s, no panic", corpus.len(), t.elapsed().as_secs_f64());
}

/// Fuzzes `read` of a file called `file_name` holding each input (the parsers that read files).
fn fuzz_file(target: &str, file_name: &str, read: impl Fn(&Path)) {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fuzz-inputs").join(target);
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join(file_name);
    fuzz(target, false, 64 << 10, |b| {
        std::fs::write(&path, b).unwrap();
        read(&path);
    });
}

#[test]
fn capture_toml() {
    let path = Path::new("capture.toml");
    fuzz("capture_toml", true, 16 << 10, |b| {
        let _ = swatch::capture::CaptureSpec::parse(&String::from_utf8_lossy(b), path);
    });
}

#[test]
fn station_toml() {
    let path = Path::new("station.toml");
    fuzz("station_toml", true, 16 << 10, |b| {
        let _ = swatch::watch::StationConfig::parse(&String::from_utf8_lossy(b), path);
    });
}

#[test]
fn exif() {
    fuzz("exif", false, 64 << 10, |b| {
        let e = swatch::hdr::exif::read_exif_exposure(b);
        let _ = e.problems.len();
    });
}

#[test]
fn exr_header() {
    fuzz_file("exr_header", "exemplar.exr", |p| {
        let _ = swatch::io::read_radiance(p);
    });
}

#[test]
fn png_mask() {
    fuzz_file("png_mask", "mask.png", |p| {
        let _ = swatch::io::read_mask(p);
    });
}

#[test]
fn jpeg_bracket() {
    fuzz_file("jpeg_bracket", "IMG_0001.jpg", |p| {
        let _ = swatch::hdr::brackets::read_bracket(p, None);
    });
}

/// Writes the seed files of `fuzz/corpus/` from the bundled captures and the poison-header
/// helpers (the files are committed; this only says where they came from).
#[test]
#[ignore]
fn regenerate_corpus() {
    use crate::util::{write_huge_exr, write_huge_jpeg, write_huge_png};
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let data = root.join("tests/data");
    let put = |target: &str, name: &str, bytes: &[u8]| {
        std::fs::create_dir_all(corpus_dir(target)).unwrap();
        std::fs::write(corpus_dir(target).join(name), bytes).unwrap();
    };
    let read = |p: PathBuf| std::fs::read(p).unwrap();
    put("capture_toml", "sample.toml", &read(data.join("sample_capture/capture.toml")));
    put("capture_toml", "bracketed.toml", &read(data.join("bracketed_capture/capture.toml")));
    put(
        "capture_toml",
        "everything.toml",
        b"[exemplar]\nroi = \"mask.png\"\npolygon = [[1, 2], [30, 2], [30, 40]]\n\n[probe]\nkind = \"mirror_ball\"\ncircle = [120.5, 80.0, 60.0]\nyaw_deg = 12.5\n\n[chart]\ndetect = true\n\n[mesostructure]\nmaster_tile = [10, 20, 64, 64]\nexemplar = \"leather_pebble\"\n\n[exposures]\n\"IMG_0001.jpg\" = 0.01\n",
    );
    put("station_toml", "station.toml", &read(root.join("config/station.toml")));
    put(
        "station_toml",
        "slurm.toml",
        b"inbox = \"in\"\noutbox = \"out\"\nworkers = 2\nexecutor = \"slurm\"\nspeed = \"fast\"\nresponse = \"calib/camera.json\"\n\n[slurm]\npartition = \"debug\"\nmax_parallel = 4\nsbatch_args = [\"--time=00:10:00\"]\npoll_s = 30\nbatch_ms = 5000\n",
    );
    let jpg = data.join("bracketed_capture/exemplar/IMG_0005.jpg");
    put("exif", "IMG_0005.jpg", &read(jpg.clone()));
    put("jpeg_bracket", "IMG_0005.jpg", &read(jpg.clone()));
    let tmp = crate::util::scratch("fuzz-corpus");
    write_huge_jpeg(&jpg, &tmp.join("huge.jpg"), 60_000, 60_000);
    put("jpeg_bracket", "huge.jpg", &read(tmp.join("huge.jpg")));
    swatch::io::write_exr(&tmp.join("small.exr"), &swatch::image::RgbImage::new(4, 4)).unwrap();
    put("exr_header", "small.exr", &read(tmp.join("small.exr")));
    write_huge_exr(&tmp.join("huge.exr"), 100_000, 100_000);
    put("exr_header", "huge.exr", &read(tmp.join("huge.exr")));
    put("png_mask", "bracketed_mask.png", &read(data.join("bracketed_capture/mask.png")));
    swatch::io::write_mask_png(&tmp.join("small.png"), &swatch::image::Mask::filled(8, 8, true)).unwrap();
    put("png_mask", "small.png", &read(tmp.join("small.png")));
    write_huge_png(&tmp.join("huge.png"), 100_000, 100_000);
    put("png_mask", "huge.png", &read(tmp.join("huge.png")));
}
