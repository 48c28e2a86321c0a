//! The HTTP API of `odisp label` and the embedded page.
//!
//! | method | path | body / answer |
//! |---|---|---|
//! | GET | `/` , `/app.js`, `/app.css` | the single-page app (embedded, works offline) |
//! | GET | `/api/info` | folder, layout, classes, settings |
//! | GET | `/api/images` | `[{id, state, objects, pending}]` |
//! | GET | `/api/image/{id}` | the stacked image's bytes |
//! | GET | `/api/annotation/{id}` | [`AnnotationJson`] |
//! | PUT | `/api/annotation/{id}` | [`SaveRequest`] → `{version, objects}`; 409 on a conflict |
//! | POST | `/api/propose` | [`ProposeRequest`] → `{right, dx, dy, score}` |
//! | POST | `/api/disparity` | [`DisparityRequest`] → `{dx, dy, x_rule, y_rule}` |
//! | POST | `/api/classes` | `{name}` → the class list |
//!
//! Boxes are `[x0, y0, x1, y1]` in per-eye pixels (0-based, continuous), the right box in the
//! right eye's own coordinates. Every error is JSON `{"error": message}` with a 4xx/5xx status.
//!
//! Other web sites are kept out ([`same_site_only`]): a request whose `Host` is neither
//! `localhost` nor an IP address (a DNS-rebinding page's own name) is refused with 403, and so is
//! a state-changing request (PUT, POST) whose `Origin` is not the server's own address.

use std::sync::Arc;

use axum::extract::rejection::JsonRejection;
use axum::extract::{Path as UrlPath, State as AxState};
use axum::http::{header, HeaderMap, Method, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use odisp_core::BBox;
use serde::{Deserialize, Serialize};
use serde_json::json;

use crate::page;
use crate::store::{disparity, ObjectInput, Store, StoreError};

/// Page settings sent with `/api/info`.
#[derive(Debug, Clone, Serialize)]
pub struct PageSettings {
    /// Save automatically when moving to another image.
    pub autosave: bool,
}

#[derive(Clone)]
struct App {
    store: Arc<Store>,
    settings: PageSettings,
}

/// An error answer.
pub struct ApiError(StatusCode, serde_json::Value);

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, Json(self.1)).into_response()
    }
}

impl From<StoreError> for ApiError {
    fn from(e: StoreError) -> Self {
        let status = match &e {
            StoreError::BadRequest(_) => StatusCode::BAD_REQUEST,
            StoreError::NotFound(_) => StatusCode::NOT_FOUND,
            StoreError::Forbidden(_) => StatusCode::FORBIDDEN,
            StoreError::Conflict { .. } => StatusCode::CONFLICT,
            StoreError::Invalid(_) => StatusCode::UNPROCESSABLE_ENTITY,
            StoreError::Io(_) => StatusCode::INTERNAL_SERVER_ERROR,
        };
        let body = match &e {
            StoreError::Conflict {
                disk, disk_version, ..
            } => json!({
                "error": e.to_string(),
                "disk_version": disk_version,
                "disk": disk.as_ref().as_ref().map(objects_json),
            }),
            _ => json!({ "error": e.to_string() }),
        };
        ApiError(status, body)
    }
}

impl From<JsonRejection> for ApiError {
    fn from(r: JsonRejection) -> Self {
        ApiError(
            r.status(),
            json!({ "error": format!("bad request body: {}", r.body_text()) }),
        )
    }
}

type ApiResult<T> = Result<T, ApiError>;

/// One object of an annotation as the page sees it.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectJson {
    pub name: String,
    pub left: BBox,
    #[serde(default)]
    pub right: Option<BBox>,
    #[serde(default)]
    pub truncated: bool,
    #[serde(default)]
    pub difficult: bool,
    #[serde(default)]
    pub pose: Option<String>,
    /// Computed by the server (ignored when sent).
    #[serde(default, skip_deserializing)]
    pub dx: Option<f32>,
    #[serde(default, skip_deserializing)]
    pub dy: Option<f32>,
}

/// `GET /api/annotation/{id}`.
#[derive(Debug, Clone, Serialize)]
pub struct AnnotationJson {
    pub id: String,
    pub file: String,
    pub eye_width: u32,
    pub eye_height: u32,
    pub verified: bool,
    pub version: String,
    pub objects: Vec<ObjectJson>,
    pub warnings: Vec<String>,
}

/// `PUT /api/annotation/{id}`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SaveRequest {
    /// The version the page loaded (`"none"` for a new file).
    pub version: String,
    #[serde(default)]
    pub verified: bool,
    pub objects: Vec<ObjectJson>,
    /// Overwrite even though the file changed on disk (the user chose to).
    #[serde(default)]
    pub force: bool,
}

/// `POST /api/propose`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ProposeRequest {
    pub id: String,
    pub left: BBox,
    #[serde(default)]
    pub max_disparity: Option<u32>,
}

/// `POST /api/disparity`.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DisparityRequest {
    pub eye_width: u32,
    pub eye_height: u32,
    pub left: BBox,
    pub right: BBox,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
struct ClassRequest {
    name: String,
}

fn objects_json(a: &odisp_data::voc::Annotation) -> Vec<ObjectJson> {
    a.objects
        .iter()
        .map(|o| ObjectJson {
            name: o.name.clone(),
            left: o.left,
            right: o.right,
            truncated: o.truncated,
            difficult: o.difficult,
            pose: Some(o.pose.clone()),
            dx: o.delta.map(|d| d.0),
            dy: o.delta.map(|d| d.1),
        })
        .collect()
}

/// Run blocking file work off the async threads.
async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, StoreError> + Send + 'static,
) -> ApiResult<T> {
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| {
            ApiError(
                StatusCode::INTERNAL_SERVER_ERROR,
                json!({ "error": format!("internal error: {e}") }),
            )
        })?
        .map_err(ApiError::from)
}

async fn info(AxState(app): AxState<App>) -> Json<serde_json::Value> {
    Json(json!({
        "folder": app.store.root().display().to_string(),
        "layout": app.store.layout(),
        "classes": app.store.classes(),
        "autosave": app.settings.autosave,
        "max_disparity": app.store.propose_config().max_disparity,
        "dy_search": app.store.propose_config().dy_search,
    }))
}

async fn images(AxState(app): AxState<App>) -> ApiResult<Json<serde_json::Value>> {
    let list = blocking(move || app.store.list()).await?;
    Ok(Json(json!(list)))
}

async fn image(AxState(app): AxState<App>, UrlPath(id): UrlPath<String>) -> ApiResult<Response> {
    let (bytes, mime) = blocking(move || app.store.image_bytes(&id)).await?;
    Ok((
        [
            (header::CONTENT_TYPE, mime),
            (header::CACHE_CONTROL, "no-cache"),
        ],
        bytes,
    )
        .into_response())
}

async fn load(
    AxState(app): AxState<App>,
    UrlPath(id): UrlPath<String>,
) -> ApiResult<Json<AnnotationJson>> {
    let l = blocking(move || app.store.load(&id)).await?;
    Ok(Json(AnnotationJson {
        id: l.entry.id.clone(),
        file: l.entry.annotation.display().to_string(),
        eye_width: l.eye_width,
        eye_height: l.eye_height,
        verified: l.annotation.verified,
        version: l.version.clone(),
        objects: objects_json(&l.annotation),
        warnings: l.warnings,
    }))
}

async fn save(
    AxState(app): AxState<App>,
    UrlPath(id): UrlPath<String>,
    body: Result<Json<SaveRequest>, JsonRejection>,
) -> ApiResult<Json<serde_json::Value>> {
    let Json(req) = body?;
    let objects: Vec<ObjectInput> = req
        .objects
        .iter()
        .map(|o| ObjectInput {
            name: o.name.clone(),
            pose: o.pose.clone(),
            truncated: o.truncated,
            difficult: o.difficult,
            left: o.left,
            right: o.right,
        })
        .collect();
    let (a, version) = blocking(move || {
        app.store
            .save(&id, &req.version, &objects, req.verified, req.force)
    })
    .await?;
    Ok(Json(json!({
        "version": version,
        "verified": a.verified,
        "objects": objects_json(&a),
    })))
}

async fn propose(
    AxState(app): AxState<App>,
    body: Result<Json<ProposeRequest>, JsonRejection>,
) -> ApiResult<Json<serde_json::Value>> {
    let Json(req) = body?;
    let p = blocking(move || app.store.propose(&req.id, &req.left, req.max_disparity)).await?;
    Ok(Json(json!({
        "right": p.right,
        "shift_x": p.shift_x,
        "shift_y": p.shift_y,
        "score": p.score,
    })))
}

async fn disparity_of(
    body: Result<Json<DisparityRequest>, JsonRejection>,
) -> ApiResult<Json<serde_json::Value>> {
    let Json(r) = body?;
    for (b, what) in [(&r.left, "left"), (&r.right, "right")] {
        if [b.x0, b.y0, b.x1, b.y1].iter().any(|v| !v.is_finite()) {
            return Err(
                StoreError::Invalid(format!("{what} box: coordinates must be numbers")).into(),
            );
        }
    }
    let d = disparity(&r.left, &r.right, r.eye_width, r.eye_height);
    Ok(Json(json!({
        "dx": d.dx,
        "dy": d.dy,
        "x_rule": d.x_rule,
        "y_rule": d.y_rule,
    })))
}

async fn add_class(
    AxState(app): AxState<App>,
    body: Result<Json<ClassRequest>, JsonRejection>,
) -> ApiResult<Json<serde_json::Value>> {
    let Json(r) = body?;
    let classes = app.store.add_class(&r.name)?;
    Ok(Json(json!({ "classes": classes })))
}

async fn not_found() -> ApiError {
    ApiError(
        StatusCode::NOT_FOUND,
        json!({ "error": "no such page or API route (see the API table in odisp-label's server.rs)" }),
    )
}

/// The host name of a `Host` header value (`name:port`, `[v6]:port`, or a bare name).
fn host_name(host: &str) -> &str {
    if let Some(rest) = host.strip_prefix('[') {
        return rest.split(']').next().unwrap_or("");
    }
    match host.rsplit_once(':') {
        Some((name, port)) if port.chars().all(|c| c.is_ascii_digit()) => name,
        _ => host,
    }
}

/// Whether a `Host` value names this machine the way a page of the server itself does:
/// `localhost` or an IP address. A domain name is what a DNS-rebinding page would send.
pub fn is_own_host(host: &str) -> bool {
    let name = host_name(host);
    name.eq_ignore_ascii_case("localhost") || name.parse::<std::net::IpAddr>().is_ok()
}

/// Why a request is refused, if it is: a foreign `Host`, or a state-changing request from
/// another origin. Requests without those headers (non-browser clients) pass.
pub fn foreign_request(method: &Method, headers: &HeaderMap) -> Option<String> {
    let host = headers.get(header::HOST).map(|v| v.to_str().unwrap_or(""));
    if let Some(h) = host {
        if !is_own_host(h) {
            return Some(format!(
                "Host `{h}` refused: the label server answers only to localhost or an IP address (this keeps other web sites out)"
            ));
        }
    }
    let reads = matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS);
    if !reads {
        if let Some(o) = headers.get(header::ORIGIN) {
            let o = o.to_str().unwrap_or("");
            let own = host.is_some_and(|h| o == format!("http://{h}"));
            if !own {
                return Some(format!(
                    "Origin `{o}` refused: only the label page itself may change annotations"
                ));
            }
        }
    }
    None
}

/// Middleware: refuse foreign requests ([`foreign_request`]) with 403.
async fn same_site_only(req: axum::extract::Request, next: axum::middleware::Next) -> Response {
    match foreign_request(req.method(), req.headers()) {
        Some(why) => ApiError(StatusCode::FORBIDDEN, json!({ "error": why })).into_response(),
        None => next.run(req).await,
    }
}

/// The router of the label tool over `store`.
pub fn router(store: Arc<Store>, settings: PageSettings) -> Router {
    let app = App { store, settings };
    Router::new()
        .route("/", get(page::index))
        .route("/app.js", get(page::script))
        .route("/app.css", get(page::style))
        .route("/api/info", get(info))
        .route("/api/images", get(images))
        .route("/api/image/{id}", get(image))
        .route("/api/annotation/{id}", get(load).put(save))
        .route("/api/propose", post(propose))
        .route("/api/disparity", post(disparity_of))
        .route("/api/classes", post(add_class))
        .fallback(not_found)
        .layer(axum::middleware::from_fn(same_site_only))
        .with_state(app)
}

/// Serve until Ctrl+C. `on_ready` gets the bound address (the port may have been 0).
pub async fn serve(
    store: Arc<Store>,
    settings: PageSettings,
    addr: std::net::SocketAddr,
    on_ready: impl FnOnce(std::net::SocketAddr),
) -> std::io::Result<()> {
    let listener = tokio::net::TcpListener::bind(addr).await?;
    on_ready(listener.local_addr()?);
    axum::serve(listener, router(store, settings))
        .with_graceful_shutdown(async {
            let _ = tokio::signal::ctrl_c().await;
        })
        .await
}
