//! `jointfree servo --live ADDR` serves the run to Foxglove over its
//! WebSocket protocol (subprotocol `foxglove.sdk.v1`), with the MCAP log's
//! topics. A plain WebSocket client here subscribes the way Foxglove does
//! and decodes what it receives: camera images, transforms, servo state.

use std::collections::{HashMap, HashSet};
use std::net::TcpListener;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use foxglove::messages::{CompressedImage, FrameTransforms};
use prost::Message as _;
use tungstenite::client::IntoClientRequest;
use tungstenite::Message;

#[test]
fn a_websocket_client_subscribes_and_receives_images_transforms_and_the_servo_state() {
    let port = TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("address").port();
    let addr = format!("127.0.0.1:{port}");
    // A run that does not end by itself: the test stops it.
    let mut child = Command::new(env!("CARGO_BIN_EXE_jointfree"))
        .args(["servo", "--ideal", "--gain", "3", "--tol-translation", "1e-12", "--tol-rotation", "1e-12", "--stall-after", "0", "--timeout", "60", "--live", &addr])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("servo starts");
    let t0 = Instant::now();
    let mut socket = loop {
        let mut req = format!("ws://{addr}").into_client_request().expect("request");
        req.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().expect("header"));
        match tungstenite::connect(req) {
            Ok((s, resp)) => {
                assert_eq!(resp.headers().get("Sec-WebSocket-Protocol").and_then(|v| v.to_str().ok()), Some("foxglove.sdk.v1"));
                break s;
            }
            Err(e) if t0.elapsed() < Duration::from_secs(30) => {
                let _ = e;
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(e) => {
                let _ = child.kill();
                panic!("no live server on {addr}: {e}");
            }
        }
    };
    let wanted = ["/camera/image", "/tf", "/servo/state", "/camera/dots"];
    let mut topic_of: HashMap<u32, String> = HashMap::new();
    let mut subscribed = false;
    let mut got: HashSet<String> = HashSet::new();
    let (mut image_ok, mut tf_z) = (false, None);
    while t0.elapsed() < Duration::from_secs(60) && !(got.len() == wanted.len() && image_ok && tf_z.is_some()) {
        let msg = match socket.read() {
            Ok(m) => m,
            Err(e) => {
                let _ = child.kill();
                panic!("live connection broke: {e}");
            }
        };
        match msg {
            Message::Text(text) => {
                let v: serde_json::Value = serde_json::from_str(&text).expect("JSON");
                if v["op"] == "advertise" && !subscribed {
                    let mut subs = Vec::new();
                    for c in v["channels"].as_array().expect("channels") {
                        let topic = c["topic"].as_str().expect("topic").to_string();
                        if wanted.contains(&topic.as_str()) {
                            let id = subs.len() as u32 + 1;
                            subs.push(serde_json::json!({"id": id, "channelId": c["id"]}));
                            topic_of.insert(id, topic);
                        }
                    }
                    if topic_of.len() == wanted.len() {
                        let sub = serde_json::json!({"op": "subscribe", "subscriptions": subs});
                        socket.send(Message::Text(sub.to_string().into())).expect("subscribe");
                        subscribed = true;
                    }
                }
            }
            Message::Binary(b) if b.first() == Some(&1) && b.len() >= 13 => {
                let sub = u32::from_le_bytes([b[1], b[2], b[3], b[4]]);
                let payload = &b[13..];
                let Some(topic) = topic_of.get(&sub) else { continue };
                got.insert(topic.clone());
                match topic.as_str() {
                    "/camera/image" => {
                        let img = CompressedImage::decode(payload).expect("a CompressedImage");
                        assert_eq!(img.format, "png");
                        let png = image::load_from_memory(&img.data).expect("a PNG");
                        assert_eq!((png.width(), png.height()), (1280, 1024), "the scenario's camera");
                        image_ok = true;
                    }
                    "/tf" => {
                        let tf = FrameTransforms::decode(payload).expect("FrameTransforms");
                        if let Some(t) = tf.transforms.iter().find(|t| t.child_frame_id == "pattern_true") {
                            tf_z = t.translation.as_ref().map(|v| v.z);
                        }
                    }
                    _ => assert!(!payload.is_empty(), "{topic}: empty message"),
                }
            }
            _ => {}
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(subscribed, "the server never advertised {wanted:?}: {topic_of:?}");
    assert_eq!(got.len(), wanted.len(), "received only {got:?}");
    assert!(image_ok, "no decodable camera image");
    // The pattern sits about 1 m in front of the camera (the scenario's mount).
    let z = tf_z.expect("a camera → pattern_true transform");
    assert!((0.9..1.2).contains(&z), "pattern at z = {z} m");
}
