//! Fuzzes the dataset.toml reader: mutated and truncated files must give a
//! value that passed validation or a named error, never a panic, and a value
//! that parses must write back to text that parses to the same value.
//!
//! Cases: `JOINTFREE_FUZZ_CASES` (default 20 000 here; the release notes
//! quote a 1 000 000-case run: `JOINTFREE_FUZZ_CASES=1000000 cargo test
//! --release -p jointfree-scene --test fuzz_dataset`).

use std::path::{Path, PathBuf};

use jointfree_scene::dataset::Dataset;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const SEED_FILE: &str = r#"format = "jointfree-dataset/1"
configuration = "eye-to-hand"

[camera]
width = 1600
height = 1200
fx = 2000.0
fy = 2001.5
cx = 799.3
cy = 601.1
distortion = [-0.08, 0.03, 0.0004, -0.0003, 0.0]

[pattern]
polarity = "dark"
viewed_from = "+z"
dots = [
  { x = -0.075, y = -0.060, r = 0.009 },
  { x = -0.045, y = -0.060, r = 0.006 },
  { x = -0.015, y = -0.060, r = 0.006 },
  { x = -0.075, y = -0.030, r = 0.006 },
  { x = -0.045, y = -0.030, r = 0.006 },
]

[[image]]
file = "images/limits_00.png"
legs = ["min", "min", "min", "min", "min", "min"]
joints = [0.101, 0.098, 0.103, 0.099, 0.100, 0.102]

[[image]]
file = "images/free_00.png"
legs = ["free", "max", "free", "min", "free", "free"]
"#;

const TOKENS: &[&str] = &[
    "nan", "inf", "-inf", "-1.0", "0", "1e308", "\"", "[", "]", "{", "}", "=", ",", "\n", "[[image]]", "[camera]",
    "legs = []", "r = -0.01", "fx = 0.0", "width = -3", "\"max\"", "\"sideways\"", "viewed_from = \"+x\"",
    "polarity = \"grey\"", "dots = []", "format = \"jointfree-dataset/2\"", "\u{0}", "é", "9999999999999999999999",
];

fn mutate(rng: &mut ChaCha8Rng, text: &str) -> String {
    let mut b: Vec<u8> = text.as_bytes().to_vec();
    for _ in 0..rng.random_range(1..4) {
        if b.is_empty() {
            break;
        }
        let at = rng.random_range(0..b.len());
        match rng.random_range(0..5) {
            0 => b[at] = rng.random(),
            1 => b.truncate(at),
            2 => {
                let t = TOKENS[rng.random_range(0..TOKENS.len())];
                b.splice(at..at, t.bytes());
            }
            3 => {
                let end = (at + rng.random_range(1..40)).min(b.len());
                b.drain(at..end);
            }
            _ => {
                // Replace a number-looking span with a token.
                let end = (at + rng.random_range(1..8)).min(b.len());
                let t = TOKENS[rng.random_range(0..TOKENS.len())];
                b.splice(at..end, t.bytes());
            }
        }
    }
    String::from_utf8_lossy(&b).into_owned()
}

#[test]
fn mutated_dataset_files_never_panic() {
    let cases: usize = std::env::var("JOINTFREE_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(20_000);
    let mut rng = ChaCha8Rng::seed_from_u64(0xDA7A5E7);
    let file = Path::new("fuzz/dataset.toml");
    let (mut ok, mut err) = (0usize, 0usize);
    for _ in 0..cases {
        let text = mutate(&mut rng, SEED_FILE);
        match Dataset::from_toml_str(&text, file, PathBuf::from("fuzz")) {
            Ok(d) => {
                ok += 1;
                assert!(d.camera.validate().is_ok() && d.pattern.validate().is_ok(), "invalid value accepted:\n{text}");
                let again = d.to_toml_string().expect("a validated data set writes back");
                let back = Dataset::from_toml_str(&again, file, PathBuf::from("fuzz")).expect("written text parses");
                assert_eq!(back, d);
            }
            Err(e) => {
                err += 1;
                // Every error names the file.
                assert!(e.to_string().contains("fuzz/dataset.toml"), "error without the file: {e}");
            }
        }
    }
    eprintln!("fuzz_dataset: {cases} cases, {ok} parsed, {err} rejected");
    assert!(err > cases / 2, "mutations should mostly break the file ({err} of {cases})");
}
