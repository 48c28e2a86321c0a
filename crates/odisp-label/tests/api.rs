//! The label tool's HTTP API, driven through the router without a socket: listing, loading,
//! proposing, saving, conflicts, racing saves, path traversal and malformed bodies.

use std::path::Path;

use axum::body::Body;
use axum::http::{Request, StatusCode};
use axum::Router;
use http_body_util::BodyExt;
use odisp_core::stereo::save_rgb;
use odisp_data::synth::{generate, SynthConfig};
use odisp_data::voc;
use serde_json::{json, Value};
use tower::ServiceExt;

mod common;
use common::app;

/// A flat folder of `n` synthetic stacked images (no annotations); returns the true annotations.
fn folder(dir: &Path, n: usize) -> Vec<voc::Annotation> {
    let cfg = SynthConfig {
        seed: 4242,
        eye_width: 320,
        eye_height: 160,
        ..SynthConfig::default()
    };
    (0..n)
        .map(|i| {
            let s = generate(&cfg, i);
            save_rgb(&s.pair.stacked(), &dir.join(format!("{}.png", s.id))).unwrap();
            s.annotation
        })
        .collect()
}

async fn call(
    app: &Router,
    method: &str,
    uri: &str,
    body: Option<&str>,
) -> (StatusCode, Value, Vec<u8>) {
    let mut req = Request::builder().method(method).uri(uri);
    if body.is_some() {
        req = req.header("content-type", "application/json");
    }
    let req = req
        .body(
            body.map(|b| Body::from(b.to_string()))
                .unwrap_or_else(Body::empty),
        )
        .unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    let status = resp.status();
    let bytes = resp
        .into_body()
        .collect()
        .await
        .unwrap()
        .to_bytes()
        .to_vec();
    let v = serde_json::from_slice(&bytes).unwrap_or(Value::Null);
    (status, v, bytes)
}

fn save_body(version: &str, objects: Value) -> String {
    json!({ "version": version, "objects": objects }).to_string()
}

#[tokio::test]
async fn list_load_propose_save_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let truth = folder(dir.path(), 2);
    let app = app(dir.path());

    let (s, page, _) = call(&app, "GET", "/", None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(page, Value::Null); // HTML, not JSON
    let (s, _, js) = call(&app, "GET", "/app.js", None).await;
    assert_eq!(s, StatusCode::OK);
    assert!(String::from_utf8_lossy(&js).contains("/api/propose"));

    let (s, info, _) = call(&app, "GET", "/api/info", None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(info["classes"], json!(["car", "pedestrian"]));
    assert_eq!(info["layout"], "flat");

    let (s, list, _) = call(&app, "GET", "/api/images", None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(list.as_array().unwrap().len(), 2);
    assert_eq!(list[0]["id"], "000000");
    assert_eq!(list[0]["state"], "none");

    let (s, img, bytes) = call(&app, "GET", "/api/image/000000", None).await;
    assert_eq!(s, StatusCode::OK, "{img}");
    assert_eq!(&bytes[1..4], b"PNG");

    let (s, a, _) = call(&app, "GET", "/api/annotation/000000", None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(a["version"], "none");
    assert_eq!(a["eye_width"], 320);
    assert_eq!(a["eye_height"], 160);
    assert_eq!(a["objects"], json!([]));

    // propose the right box of the first untruncated object with a disparity
    let o = truth[0]
        .objects
        .iter()
        .find(|o| !o.truncated && o.delta.is_some() && o.left.width() > 12.0)
        .expect("a visible object");
    let (s, p, _) = call(
        &app,
        "POST",
        "/api/propose",
        Some(&json!({ "id": "000000", "left": o.left }).to_string()),
    )
    .await;
    assert_eq!(s, StatusCode::OK, "{p}");
    let dx = o.delta.unwrap().0;
    let got = p["shift_x"].as_f64().unwrap() as f32;
    assert!((got - dx).abs() <= 2.0, "proposed {got}, true {dx}");
    // a search range beyond the eye's width is refused at once (it once allocated and scanned
    // 5 x max_disparity scores: gigabytes and minutes for a u32 near its maximum)
    let t = std::time::Instant::now();
    let (s, e, _) = call(
        &app,
        "POST",
        "/api/propose",
        Some(
            &json!({ "id": "000000", "left": o.left, "max_disparity": 4_000_000_000u32 })
                .to_string(),
        ),
    )
    .await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    assert!(
        e["error"]
            .as_str()
            .unwrap()
            .contains("max_disparity 4000000000"),
        "{e}"
    );
    assert!(t.elapsed().as_secs_f64() < 5.0);

    // the live disparity is the library's: a box touching the left edge uses the far sides
    let (s, d, _) = call(
        &app,
        "POST",
        "/api/disparity",
        Some(r#"{"eye_width":320,"eye_height":160,"left":[0,10,40,50],"right":[0,10,30,50]}"#),
    )
    .await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(d["dx"], 10.0);
    assert_eq!(d["x_rule"], "near_edge");

    // save: the file is written through the library's writer, dx computed from the boxes
    let body = save_body(
        "none",
        json!([{ "name": "car", "left": o.left, "right": p["right"] },
               { "name": "pedestrian", "left": [5, 5, 20, 40] }]),
    );
    let (s, r, _) = call(&app, "PUT", "/api/annotation/000000", Some(&body)).await;
    assert_eq!(s, StatusCode::OK, "{r}");
    let xml = dir.path().join("000000.xml");
    let on_disk = voc::read(&xml).unwrap().annotation;
    assert_eq!(on_disk.objects.len(), 2);
    assert_eq!(on_disk.width, 320);
    assert_eq!(on_disk.height, 320);
    let saved_dx = on_disk.objects[0].delta.unwrap().0;
    assert!(
        (saved_dx - got).abs() < 0.02,
        "saved {saved_dx} vs proposed {got}"
    );
    assert!(on_disk.objects[1].right.is_none());
    assert_eq!(
        r["version"],
        json!(odisp_label::store::version_of(
            &std::fs::read(&xml).unwrap()
        ))
    );

    // list shows it labelled, with one pair waiting for a right box; reload gives the same
    let (_, list, _) = call(&app, "GET", "/api/images", None).await;
    assert_eq!(list[0]["state"], "labelled");
    assert_eq!(list[0]["pending"], 1);
    let (_, a, _) = call(&app, "GET", "/api/annotation/000000", None).await;
    assert_eq!(a["version"], r["version"]);
    assert_eq!(a["objects"].as_array().unwrap().len(), 2);

    // verified
    let v = r["version"].as_str().unwrap();
    let body = json!({ "version": v, "verified": true, "objects": a["objects"].as_array().unwrap().iter().map(|o| json!({"name": o["name"], "left": o["left"], "right": o["right"]})).collect::<Vec<_>>() }).to_string();
    let (s, _, _) = call(&app, "PUT", "/api/annotation/000000", Some(&body)).await;
    assert_eq!(s, StatusCode::OK);
    assert!(voc::read(&xml).unwrap().annotation.verified);
    let (_, list, _) = call(&app, "GET", "/api/images", None).await;
    assert_eq!(list[0]["state"], "verified");
}

#[tokio::test]
async fn conflict_when_the_file_changed_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    folder(dir.path(), 1);
    let app = app(dir.path());
    let body = save_body(
        "none",
        json!([{ "name": "car", "left": [10, 10, 50, 40], "right": [5, 10, 45, 40] }]),
    );
    let (s, r, _) = call(&app, "PUT", "/api/annotation/000000", Some(&body)).await;
    assert_eq!(s, StatusCode::OK);
    let v1 = r["version"].as_str().unwrap().to_string();

    // someone else edits the file
    let xml = dir.path().join("000000.xml");
    let mut other = voc::read(&xml).unwrap().annotation;
    other.objects[0].name = "pedestrian".into();
    voc::write(&other, &xml).unwrap();
    let theirs = std::fs::read(&xml).unwrap();

    let body = save_body(&v1, json!([]));
    let (s, r, _) = call(&app, "PUT", "/api/annotation/000000", Some(&body)).await;
    assert_eq!(s, StatusCode::CONFLICT, "{r}");
    assert!(r["error"].as_str().unwrap().contains("changed on disk"));
    assert_eq!(r["disk"][0]["name"], "pedestrian");
    assert_eq!(
        std::fs::read(&xml).unwrap(),
        theirs,
        "the other edit was overwritten"
    );

    // a "none" version when a file exists is a conflict too (the file appeared meanwhile)
    let (s, _, _) = call(
        &app,
        "PUT",
        "/api/annotation/000000",
        Some(&save_body("none", json!([]))),
    )
    .await;
    assert_eq!(s, StatusCode::CONFLICT);

    // overwriting on purpose works
    let body = json!({ "version": v1, "objects": [], "force": true }).to_string();
    let (s, _, _) = call(&app, "PUT", "/api/annotation/000000", Some(&body)).await;
    assert_eq!(s, StatusCode::OK);
    assert!(voc::read(&xml).unwrap().annotation.objects.is_empty());
}

#[tokio::test]
async fn racing_saves_leave_one_valid_file() {
    let dir = tempfile::tempdir().unwrap();
    folder(dir.path(), 1);
    let app = app(dir.path());
    let mut tasks = Vec::new();
    for k in 0..8 {
        let app = app.clone();
        tasks.push(tokio::spawn(async move {
            let body = save_body(
                "none",
                json!([{ "name": "car", "left": [10 + k, 10, 50 + k, 40], "right": [5, 10, 45, 40] }]),
            );
            call(&app, "PUT", "/api/annotation/000000", Some(&body)).await.0
        }));
    }
    let mut ok = 0;
    for t in tasks {
        match t.await.unwrap() {
            StatusCode::OK => ok += 1,
            StatusCode::CONFLICT => {}
            s => panic!("unexpected {s}"),
        }
    }
    assert_eq!(ok, 1, "exactly one save from version `none` may win");
    let a = voc::read(&dir.path().join("000000.xml"))
        .unwrap()
        .annotation;
    assert_eq!(a.objects.len(), 1);
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(leftovers.is_empty(), "temporary files left: {leftovers:?}");
}

#[tokio::test]
async fn paths_outside_the_folder_are_refused() {
    let outer = tempfile::tempdir().unwrap();
    let dir = outer.path().join("data");
    std::fs::create_dir(&dir).unwrap();
    folder(&dir, 1);
    std::fs::write(outer.path().join("secret.xml"), "TOP-SECRET-CONTENT").unwrap();
    std::fs::copy(dir.join("000000.png"), outer.path().join("outside.png")).unwrap();
    #[cfg(unix)]
    std::os::unix::fs::symlink(outer.path().join("outside.png"), dir.join("link.png")).unwrap();
    let app = app(&dir);
    for uri in [
        "/api/image/..%2Fsecret",
        "/api/image/%2E%2E%2Foutside",
        "/api/image/..",
        "/api/annotation/..%2F..%2Fetc%2Fpasswd",
        "/api/annotation/%2Fetc%2Fpasswd",
        "/api/image/..%5Csecret",
        "/api/image/000000.png%00",
        "/api/image/../secret.xml",
        "/../secret.xml",
    ] {
        let (s, v, bytes) = call(&app, "GET", uri, None).await;
        assert!(
            s.is_client_error(),
            "{uri}: {s} {}",
            String::from_utf8_lossy(&bytes)
        );
        assert!(
            !String::from_utf8_lossy(&bytes).contains("TOP-SECRET"),
            "{uri} leaked: {v}"
        );
    }
    #[cfg(unix)]
    {
        let (s, v, _) = call(&app, "GET", "/api/image/link", None).await;
        assert_eq!(s, StatusCode::FORBIDDEN, "{v}");
        let (s, _, _) = call(
            &app,
            "PUT",
            "/api/annotation/link",
            Some(&save_body("none", json!([]))),
        )
        .await;
        assert_eq!(s, StatusCode::FORBIDDEN);
        // a symlinked annotation pointing outside is not written through
        std::os::unix::fs::symlink(outer.path().join("secret.xml"), dir.join("000000.xml"))
            .unwrap();
        let (s, _, _) = call(
            &app,
            "PUT",
            "/api/annotation/000000",
            Some(&save_body("none", json!([]))),
        )
        .await;
        assert_eq!(s, StatusCode::FORBIDDEN);
        assert_eq!(
            std::fs::read_to_string(outer.path().join("secret.xml")).unwrap(),
            "TOP-SECRET-CONTENT"
        );
    }
    let (s, _, _) = call(&app, "GET", "/api/image/nope", None).await;
    assert_eq!(s, StatusCode::NOT_FOUND);
}

#[tokio::test]
async fn malformed_requests_get_4xx_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    folder(dir.path(), 1);
    let app = app(dir.path());
    let cases: Vec<(&str, &str, &str)> = vec![
        ("PUT", "/api/annotation/000000", "{not json"),
        ("PUT", "/api/annotation/000000", r#"{"objects": []}"#),
        (
            "PUT",
            "/api/annotation/000000",
            r#"{"version":"none","objects":[{"name":"car","left":[1,2,3]}]}"#,
        ),
        (
            "PUT",
            "/api/annotation/000000",
            r#"{"version":"none","objects":[],"extra":1}"#,
        ),
        // degenerate, outside, unknown class, right box outside
        (
            "PUT",
            "/api/annotation/000000",
            r#"{"version":"none","objects":[{"name":"car","left":[10,10,10,30]}]}"#,
        ),
        (
            "PUT",
            "/api/annotation/000000",
            r#"{"version":"none","objects":[{"name":"car","left":[300,10,400,30]}]}"#,
        ),
        (
            "PUT",
            "/api/annotation/000000",
            r#"{"version":"none","objects":[{"name":"tank","left":[10,10,40,30]}]}"#,
        ),
        (
            "PUT",
            "/api/annotation/000000",
            r#"{"version":"none","objects":[{"name":"car","left":[10,10,40,30],"right":[10,150,40,170]}]}"#,
        ),
        ("POST", "/api/propose", r#"{"id":"000000"}"#),
        (
            "POST",
            "/api/propose",
            r#"{"id":"000000","left":[10,10,11,11]}"#,
        ),
        (
            "POST",
            "/api/propose",
            r#"{"id":"../x","left":[10,10,40,40]}"#,
        ),
        ("POST", "/api/disparity", r#"[]"#),
        ("POST", "/api/classes", r#"{"name":""}"#),
        ("POST", "/api/classes", r#"{"name":"a\u0007b"}"#),
        ("GET", "/api/nothing", ""),
    ];
    for (m, uri, body) in cases {
        let b = (!body.is_empty()).then_some(body);
        let (s, v, raw) = call(&app, m, uri, b).await;
        assert!(
            s.is_client_error(),
            "{m} {uri} {body}: {s} {}",
            String::from_utf8_lossy(&raw)
        );
        let msg = v["error"].as_str().unwrap_or_default();
        assert!(msg.len() > 10, "{m} {uri} {body}: no message: {v}");
    }
    assert!(
        !dir.path().join("000000.xml").exists(),
        "an invalid save wrote a file"
    );
    // a body without content type is refused too, not a crash
    let req = Request::builder()
        .method("PUT")
        .uri("/api/annotation/000000")
        .body(Body::from("{}"))
        .unwrap();
    let resp = app.clone().oneshot(req).await.unwrap();
    assert!(resp.status().is_client_error());
    // adding a class makes it usable
    let (s, v, _) = call(&app, "POST", "/api/classes", Some(r#"{"name":"tank"}"#)).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(v["classes"], json!(["car", "pedestrian", "tank"]));
    let (s, _, _) = call(
        &app,
        "PUT",
        "/api/annotation/000000",
        Some(r#"{"version":"none","objects":[{"name":"tank","left":[10,10,40,30]}]}"#),
    )
    .await;
    assert_eq!(s, StatusCode::OK);
}

#[tokio::test]
async fn voc_layout_and_plain_labelimg_files() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    std::fs::create_dir_all(root.join("JPEGImages")).unwrap();
    let cfg = SynthConfig {
        seed: 5,
        eye_width: 320,
        eye_height: 160,
        ..SynthConfig::default()
    };
    let s = generate(&cfg, 0);
    save_rgb(&s.pair.stacked(), &root.join("JPEGImages/000000.png")).unwrap();
    // a plain labelImg file: one box, no bndbox2, no delta, a class not in --classes
    std::fs::create_dir_all(root.join("Annotations")).unwrap();
    std::fs::write(
        root.join("Annotations/000000.xml"),
        "<annotation><folder>JPEGImages</folder><filename>000000.png</filename><size><width>320</width><height>320</height><depth>3</depth></size><segmented>0</segmented><object><name>bus</name><pose>Unspecified</pose><truncated>0</truncated><difficult>0</difficult><bndbox><xmin>11</xmin><ymin>21</ymin><xmax>60</xmax><ymax>70</ymax></bndbox></object></annotation>",
    )
    .unwrap();
    let app = app(root);
    let (_, info, _) = call(&app, "GET", "/api/info", None).await;
    assert_eq!(info["layout"], "voc");
    assert_eq!(info["classes"], json!(["car", "pedestrian", "bus"]));
    let (_, list, _) = call(&app, "GET", "/api/images", None).await;
    assert_eq!(list[0]["state"], "labelled");
    assert_eq!(list[0]["pending"], 1);
    let (s, a, _) = call(&app, "GET", "/api/annotation/000000", None).await;
    assert_eq!(s, StatusCode::OK);
    assert_eq!(a["objects"][0]["name"], "bus");
    assert_eq!(a["objects"][0]["left"], json!([10.0, 20.0, 60.0, 70.0]));
    assert_eq!(a["objects"][0]["right"], Value::Null);
    // give it a right box and save: written to Annotations/
    let body = save_body(
        a["version"].as_str().unwrap(),
        json!([{ "name": "bus", "left": [10, 20, 60, 70], "right": [2, 20, 52, 70] }]),
    );
    let (s, r, _) = call(&app, "PUT", "/api/annotation/000000", Some(&body)).await;
    assert_eq!(s, StatusCode::OK, "{r}");
    let back = voc::read(&root.join("Annotations/000000.xml"))
        .unwrap()
        .annotation;
    assert_eq!(back.objects[0].delta, Some((8.0, 0.0)));
    assert_eq!(back.folder, "JPEGImages");

    // an unreadable annotation is reported, not overwritten silently
    std::fs::write(root.join("Annotations/000000.xml"), "<annotation><size>").unwrap();
    let (s, v, _) = call(&app, "GET", "/api/annotation/000000", None).await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    let (_, list, _) = call(&app, "GET", "/api/images", None).await;
    assert_eq!(list[0]["state"], "broken");
    let (s, _, _) = call(
        &app,
        "PUT",
        "/api/annotation/000000",
        Some(&save_body("x", json!([]))),
    )
    .await;
    assert_eq!(s, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(
        std::fs::read_to_string(root.join("Annotations/000000.xml")).unwrap(),
        "<annotation><size>"
    );
}

/// A DNS-rebinding page reaches the server under its own host name and sends its own origin:
/// both are refused, and the annotation stays as it was; the page of the server itself passes.
#[tokio::test]
async fn other_sites_cannot_read_or_rewrite_annotations() {
    let dir = tempfile::tempdir().unwrap();
    folder(dir.path(), 1);
    let app = app(dir.path());
    let id = "000000";
    let send = |method: &'static str, host: &'static str, origin: Option<&'static str>| {
        let app = app.clone();
        async move {
            let mut req = Request::builder()
                .method(method)
                .uri(format!("/api/annotation/{id}"))
                .header("host", host)
                .header("content-type", "application/json");
            if let Some(o) = origin {
                req = req.header("origin", o);
            }
            let body = if method == "PUT" {
                save_body(
                    "none",
                    json!([{"name": "car", "left": [1.0, 1.0, 20.0, 20.0]}]),
                )
            } else {
                String::new()
            };
            let resp = app
                .oneshot(req.body(Body::from(body)).unwrap())
                .await
                .unwrap();
            resp.status()
        }
    };
    assert_eq!(
        send("GET", "evil.example:8321", None).await,
        StatusCode::FORBIDDEN
    );
    assert_eq!(
        send("PUT", "evil.example:8321", Some("http://evil.example:8321")).await,
        StatusCode::FORBIDDEN
    );
    assert_eq!(
        send("PUT", "127.0.0.1:8321", Some("http://evil.example:8321")).await,
        StatusCode::FORBIDDEN
    );
    assert!(
        !dir.path().join(format!("{id}.xml")).exists(),
        "nothing written by a refused request"
    );
    assert_eq!(send("GET", "localhost:8321", None).await, StatusCode::OK);
    assert_eq!(send("GET", "[::1]:8321", None).await, StatusCode::OK);
    assert_eq!(
        send("PUT", "127.0.0.1:8321", Some("http://127.0.0.1:8321")).await,
        StatusCode::OK
    );
    assert!(dir.path().join(format!("{id}.xml")).exists());
}

/// A text field with a control character would make an XML file other tools cannot read: refused.
#[tokio::test]
async fn control_characters_in_text_fields_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    folder(dir.path(), 1);
    let app = app(dir.path());
    let body = save_body(
        "none",
        json!([{"name": "car", "left": [1.0, 1.0, 20.0, 20.0], "pose": "Left\u{0}"}]),
    );
    let (status, v, _) = call(&app, "PUT", "/api/annotation/000000", Some(&body)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert!(v["error"].as_str().unwrap().contains("pose"), "{v}");
    assert!(!dir.path().join("000000.xml").exists());
    // a character XML does not allow at all (the writer would drop it and leave an empty name)
    let body = json!({ "name": "\u{FFFE}" }).to_string();
    let (status, v, _) = call(&app, "POST", "/api/classes", Some(&body)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    let body = save_body(
        "none",
        json!([{"name": "car", "left": [1.0, 1.0, 20.0, 20.0], "pose": "L\u{FFFF}"}]),
    );
    let (status, v, _) = call(&app, "PUT", "/api/annotation/000000", Some(&body)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert!(v["error"].as_str().unwrap().contains("U+FFFF"), "{v}");
}

#[tokio::test]
async fn the_class_list_is_bounded() {
    let dir = tempfile::tempdir().unwrap();
    folder(dir.path(), 1);
    let app = app(dir.path());
    for k in 2..odisp_label::store::MAX_CLASSES {
        let body = json!({ "name": format!("c{k}") }).to_string();
        let (status, v, _) = call(&app, "POST", "/api/classes", Some(&body)).await;
        assert_eq!(status, StatusCode::OK, "{v}");
    }
    let (status, v, _) = call(&app, "POST", "/api/classes", Some(r#"{"name":"one more"}"#)).await;
    assert_eq!(status, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert!(v["error"].as_str().unwrap().contains("full"), "{v}");
    // a class already in the list is still fine
    let (status, _, _) = call(&app, "POST", "/api/classes", Some(r#"{"name":"car"}"#)).await;
    assert_eq!(status, StatusCode::OK);
}
