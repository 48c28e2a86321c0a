//! The label server's request bodies, mutated from valid ones (bytes replaced, inserted and
//! deleted; numbers out of range, NaN-like and huge values, control characters spliced in): no
//! request panics the server or gets a 5xx, every refusal is JSON with a message, and every save
//! the server accepts leaves a file that the VOC reader (and so any XML reader) reads. Cases:
//! `PROPTEST_CASES`.

use std::path::Path;

use axum::body::Body;
use axum::http::Request;
use axum::Router;
use http_body_util::BodyExt;
use odisp_core::stereo::save_rgb;
use odisp_data::synth::{generate, SynthConfig};
use odisp_data::voc;
use proptest::prelude::*;
use tower::ServiceExt;

mod common;

const TOKENS: &[&str] = &[
    "1e30",
    "-1e30",
    "1e400",
    "-1",
    "0",
    "4294967296",
    "18446744073709551615",
    "null",
    "true",
    "\"\"",
    "\"\\u0000\"",
    "\"\\u001b\"",
    "\"\\ufffe\"",
    "[]",
    "{}",
    "[0,0,0,0]",
    "[1,2,3]",
    ",",
    "\"..\"",
    "\"../x\"",
    "\"car\\u0000\"",
    "\"a\\nb\"",
];

const BODIES: &[(&str, &str, &str)] = &[
    (
        "PUT",
        "/api/annotation/000000",
        r#"{"version":"none","force":true,"verified":false,"objects":[{"name":"car","pose":"Left","truncated":false,"difficult":false,"left":[10,10,40,30],"right":[5,10,35,30]}]}"#,
    ),
    (
        "POST",
        "/api/propose",
        r#"{"id":"000000","left":[10,10,40,30],"max_disparity":40}"#,
    ),
    (
        "POST",
        "/api/disparity",
        r#"{"eye_width":320,"eye_height":160,"left":[10,10,40,30],"right":[5,10,35,30]}"#,
    ),
    ("POST", "/api/classes", r#"{"name":"tank"}"#),
];

/// (which body, its edits)
fn request() -> impl Strategy<Value = (usize, String)> {
    (
        0..BODIES.len(),
        prop::collection::vec((0u8..4, any::<usize>(), any::<u8>()), 0..6),
    )
        .prop_map(|(k, edits)| {
            let mut b = BODIES[k].2.as_bytes().to_vec();
            for (kind, pos, byte) in edits {
                let p = pos % (b.len() + 1);
                match kind {
                    0 if p < b.len() => b[p] = byte,
                    1 => b.insert(p, byte),
                    2 if p < b.len() => {
                        b.remove(p);
                    }
                    _ => {
                        let t = TOKENS[byte as usize % TOKENS.len()].as_bytes();
                        // replace the value after the nearest ':' or '[' or ','
                        let at = b[..p]
                            .iter()
                            .rposition(|c| b":[,".contains(c))
                            .map_or(0, |i| i + 1);
                        let end = b[at..]
                            .iter()
                            .position(|c| b",]}".contains(c))
                            .map_or(b.len(), |i| at + i);
                        b.splice(at..end, t.iter().copied());
                    }
                }
            }
            (k, String::from_utf8_lossy(&b).into_owned())
        })
}

/// The router over one synthetic stacked pair, `000000.png`.
fn app_with_one_pair(dir: &Path) -> Router {
    let cfg = SynthConfig {
        seed: 7,
        eye_width: 320,
        eye_height: 160,
        ..SynthConfig::default()
    };
    save_rgb(&generate(&cfg, 0).pair.stacked(), &dir.join("000000.png")).unwrap();
    common::app(dir)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(256), ..ProptestConfig::default() })]
    #[test]
    fn mutated_bodies_never_break_the_server_or_the_files((k, body) in request()) {
        thread_local! {
            static SETUP: (tempfile::TempDir, Router, tokio::runtime::Runtime) = {
                let dir = tempfile::tempdir().unwrap();
                let app = app_with_one_pair(dir.path());
                let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
                (dir, app, rt)
            };
        }
        let (method, uri, _) = BODIES[k];
        let (status, bytes, file) = SETUP.with(|(dir, app, rt)| {
            rt.block_on(async {
                let req = Request::builder()
                    .method(method)
                    .uri(uri)
                    .header("content-type", "application/json")
                    .body(Body::from(body.clone()))
                    .unwrap();
                let resp = app.clone().oneshot(req).await.unwrap();
                let status = resp.status();
                let bytes = resp.into_body().collect().await.unwrap().to_bytes().to_vec();
                (status, bytes, dir.path().join("000000.xml"))
            })
        });
        prop_assert!(!status.is_server_error(), "{} {}: {} {}", method, body, status, String::from_utf8_lossy(&bytes));
        if status.is_client_error() {
            let v: serde_json::Value = serde_json::from_slice(&bytes).unwrap_or_default();
            prop_assert!(v["error"].as_str().is_some_and(|m| m.len() > 5), "{} {}: {}", method, body, String::from_utf8_lossy(&bytes));
        }
        if method == "PUT" && status.is_success() {
            let text = std::fs::read_to_string(&file).unwrap();
            prop_assert!(text.chars().all(voc::is_xml_char), "{:?}", text);
            let back = voc::parse(&text, &file);
            prop_assert!(back.is_ok(), "{} wrote a file the reader refuses: {:?}", body, back);
        }
    }
}
