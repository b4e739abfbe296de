//! Fuzzes the rig protocol's decoder with a seeded mutation loop: valid
//! messages of every kind with bytes flipped, inserted, deleted, truncated,
//! lengths rewritten, and random bytes. Each input decodes to a message
//! that re-encodes to a prefix-consistent valid message, or to a
//! `ProtocolError`; never a panic, never an allocation driven by a length
//! over the limit. Case `k` is drawn from seed `k`.
//!
//! Cases: `JOINTFREE_FUZZ_CASES` (default 20 000: about a second). A longer
//! run: `JOINTFREE_FUZZ_CASES=1000000 cargo test --release -p jointfree-rig --test fuzz_protocol -- --nocapture`.

use std::panic::{catch_unwind, AssertUnwindSafe};

use jointfree_kinematics::se3::pose_from_vectors;
use jointfree_kinematics::Vector3;
use jointfree_rig::protocol::{decode, encode, read_message, CommandMsg, FrameMsg, Message, ProtocolError, RigStatus, StateMsg, Welcome, HEADER_LEN};
use jointfree_rig::SimTruth;
use jointfree_scene::{Configuration, GrayImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn cases() -> u64 {
    std::env::var("JOINTFREE_FUZZ_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(20_000)
}

fn seeds() -> Vec<Vec<u8>> {
    let mut img = GrayImage::new(7, 5, 255);
    img.data.iter_mut().enumerate().for_each(|(i, v)| *v = (i * 37 % 256) as u16);
    let mut img16 = GrayImage::new(3, 2, 65535);
    img16.data.copy_from_slice(&[0, 65535, 300, 7, 9, 1000]);
    let truth = SimTruth { fixed_from_mobile: pose_from_vectors(Vector3::new(0.01, 0.02, 0.9), Vector3::new(3.1, 0.0, 0.1)), leg_lengths: [0.3; 6] };
    [
        Message::Hello { name: "c".into() },
        Message::Welcome(Welcome { width: 7, height: 5, frame_period_s: 0.01, watchdog_s: 0.03, configuration: Configuration::EyeToHand, name: "r".into() }),
        Message::Frame(FrameMsg { index: 3, timestamp: 0.03, image: Some(img), truth: Some(truth) }),
        Message::Frame(FrameMsg { index: 4, timestamp: 0.04, image: Some(img16), truth: None }),
        Message::Command(CommandMsg { seq: 9, frame_index: 3, q_dot: [0.001; 6] }),
        Message::State(StateMsg { last_seq: 9, commands: 9, refused: 0, watchdog_stops: 1, status: RigStatus::Running, message: "ok".into() }),
        Message::Bye { reason: "bye".into() },
    ]
    .iter()
    .map(encode)
    .collect()
}

fn mutate(rng: &mut ChaCha8Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut b = seeds[rng.random_range(0..seeds.len())].clone();
    match rng.random_range(0..6) {
        0 => b = (0..rng.random_range(0..64)).map(|_| rng.random()).collect(),
        1 => b.truncate(rng.random_range(0..=b.len())),
        2 => {
            // Rewrite the length field: small, large, or the maximum u32.
            let len: u32 = match rng.random_range(0..3) {
                0 => rng.random_range(0..64),
                1 => rng.random(),
                _ => u32::MAX,
            };
            b[8..12].copy_from_slice(&len.to_le_bytes());
        }
        _ => {
            for _ in 0..rng.random_range(1..6) {
                let i = rng.random_range(0..b.len());
                match rng.random_range(0..3) {
                    0 => b[i] = rng.random(),
                    1 => b.insert(i, rng.random()),
                    _ => {
                        b.remove(i);
                    }
                }
                if b.is_empty() {
                    break;
                }
            }
        }
    }
    b
}

#[test]
fn the_decoder_never_panics_and_what_it_accepts_is_valid() {
    let seeds = seeds();
    let n = cases();
    let (mut accepted, mut refused) = (0u64, 0u64);
    for k in 0..n {
        let mut rng = ChaCha8Rng::seed_from_u64(k ^ 0x5EED_0000);
        let bytes = mutate(&mut rng, &seeds);
        let outcome = catch_unwind(AssertUnwindSafe(|| {
            let d = decode(&bytes);
            let r = read_message(&mut std::io::Cursor::new(bytes.clone()));
            (d, r)
        }));
        let Ok((d, r)) = outcome else { panic!("case {k} panicked on {bytes:02x?}") };
        match d {
            Ok((m, used)) => {
                accepted += 1;
                assert!(used >= HEADER_LEN && used <= bytes.len(), "case {k}");
                // What was accepted is a message this end would itself write, bit for bit.
                let again = encode(&m);
                assert_eq!(decode(&again), Ok((m.clone(), again.len())), "case {k}");
                assert_eq!(&again[..], &bytes[..used], "case {k}: accepted bytes that do not re-encode the same");
                assert!(r.is_ok(), "case {k}: the stream reader refused what decode accepted: {r:?}");
            }
            Err(e) => {
                refused += 1;
                assert!(!matches!(e, ProtocolError::Io(_)), "case {k}: {e}");
                assert!(r.is_err(), "case {k}: the stream reader accepted what decode refused ({e})");
            }
        }
    }
    println!("{n} cases: {accepted} accepted, {refused} refused");
    assert!(refused > n / 2, "the mutations hardly ever broke a message: {refused} of {n}");
    assert!(accepted > 0, "no mutated message was ever accepted");
}
