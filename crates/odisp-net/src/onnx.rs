//! ONNX export of a (BatchNorm-folded) OD-SSD, written directly from the weights.
//!
//! The network has five operator types (Conv, Relu, MaxPool, Concat, Split for the fold), so the
//! graph is emitted here node by node with a small protobuf writer for the few ONNX messages it
//! needs (ModelProto, GraphProto, NodeProto, AttributeProto, TensorProto, ValueInfoProto; field
//! numbers from `onnx.proto`, IR version 8, opset 13). The graph stops at the raw per-map head
//! outputs (NCHW, named `conf_K` / `loc_K`); the reshape to per-prior rows, decoding and NMS are
//! `odisp_ssd::heads_to_priors` + `decode`, shared by every engine so that they decode identically.
//! The whole [`ModelMeta`] (preset, classes, priors, variances, normalisation, training record) is
//! stored as the metadata entry `odisp`, with readable copies under `preset`, `classes` and
//! `normalisation`. Batch 1. The input's height and width are the preset's ([`export`]: static
//! shapes, as NPU toolchains want them) or free ([`export_any_size`]: the same graph at any eye
//! size whose sides are multiples of 16, so that one file also runs the zoomed pass at 2x).

use burn::nn::conv::Conv2d;
use burn::nn::PaddingConfig2d;
use burn::tensor::Tensor;

use crate::model::{ConvBn, OdSsd};
use crate::modelfile::ModelMeta;

// ---------- protobuf wire format ----------

#[derive(Default)]
struct Msg(Vec<u8>);

impl Msg {
    fn varint(&mut self, mut v: u64) {
        while v >= 0x80 {
            self.0.push((v as u8 & 0x7f) | 0x80);
            v >>= 7;
        }
        self.0.push(v as u8);
    }
    fn tag(&mut self, field: u32, wire: u8) {
        self.varint(((field as u64) << 3) | wire as u64);
    }
    fn int(&mut self, field: u32, v: i64) {
        self.tag(field, 0);
        self.varint(v as u64);
    }
    fn bytes(&mut self, field: u32, b: &[u8]) {
        self.tag(field, 2);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
    }
    fn str(&mut self, field: u32, s: &str) {
        self.bytes(field, s.as_bytes());
    }
    fn msg(&mut self, field: u32, m: Msg) {
        self.bytes(field, &m.0);
    }
}

const FLOAT: i64 = 1;

fn tensor_proto(name: &str, dims: &[usize], elem: i64, raw: &[u8]) -> Msg {
    let mut t = Msg::default();
    for &d in dims {
        t.int(1, d as i64);
    }
    t.int(2, elem);
    t.str(8, name);
    t.bytes(9, raw);
    t
}

/// One dimension of a value's shape: a number, or a name for a size fixed only at run time.
enum Dim<'a> {
    Fixed(usize),
    Free(&'a str),
}

fn value_info(name: &str, dims: &[usize]) -> Msg {
    let dims: Vec<Dim> = dims.iter().map(|&d| Dim::Fixed(d)).collect();
    value_info_dims(name, &dims)
}

fn value_info_dims(name: &str, dims: &[Dim]) -> Msg {
    let mut shape = Msg::default();
    for d in dims {
        let mut dim = Msg::default();
        match d {
            Dim::Fixed(v) => dim.int(1, *v as i64),
            Dim::Free(p) => dim.str(2, p),
        }
        shape.msg(1, dim);
    }
    let mut tt = Msg::default();
    tt.int(1, FLOAT);
    tt.msg(2, shape);
    let mut ty = Msg::default();
    ty.msg(1, tt);
    let mut v = Msg::default();
    v.str(1, name);
    v.msg(2, ty);
    v
}

enum Attr<'a> {
    Int(i64),
    Ints(&'a [i64]),
}

fn attribute(name: &str, a: Attr) -> Msg {
    let mut m = Msg::default();
    m.str(1, name);
    match a {
        Attr::Int(v) => {
            m.int(3, v);
            m.int(20, 2);
        }
        Attr::Ints(vs) => {
            for &v in vs {
                m.int(8, v);
            }
            m.int(20, 7);
        }
    }
    m
}

// ---------- graph builder with shape tracking ----------

/// `[channels, height, width]` of a value (batch 1).
type Shape = [usize; 3];

struct Graph {
    nodes: Vec<Msg>,
    inits: Vec<Msg>,
    infos: Vec<Msg>,
    next: usize,
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_to_vec::<f32>()
        .expect("f32 weights")
}

impl Graph {
    fn name(&mut self, prefix: &str) -> String {
        self.next += 1;
        format!("{prefix}_{}", self.next)
    }

    fn node(&mut self, op: &str, inputs: &[&str], output: &str, attrs: Vec<Msg>) {
        self.node_outputs(op, inputs, &[output], attrs)
    }

    fn node_outputs(&mut self, op: &str, inputs: &[&str], outputs: &[&str], attrs: Vec<Msg>) {
        let mut n = Msg::default();
        for i in inputs {
            n.str(1, i);
        }
        for o in outputs {
            n.str(2, o);
        }
        let name = self.name(&op.to_ascii_lowercase());
        n.str(3, &name);
        n.str(4, op);
        for a in attrs {
            n.msg(5, a);
        }
        self.nodes.push(n);
    }

    fn info(&mut self, name: &str, s: Shape) {
        self.infos.push(value_info(name, &[1, s[0], s[1], s[2]]));
    }

    fn conv(&mut self, x: &str, s: Shape, c: &Conv2d, out_name: Option<&str>) -> (String, Shape) {
        let w = c.weight.val();
        let [cout, cin_g, kh, kw] = w.dims();
        let wname = self.name("weight");
        self.inits.push(tensor_proto(
            &wname,
            &[cout, cin_g, kh, kw],
            FLOAT,
            &f32_bytes(&values(w)),
        ));
        let mut inputs = vec![x.to_string(), wname];
        if let Some(b) = &c.bias {
            let bname = self.name("bias");
            self.inits.push(tensor_proto(
                &bname,
                &[cout],
                FLOAT,
                &f32_bytes(&values(b.val())),
            ));
            inputs.push(bname);
        }
        let (pt, pl, pb, pr) = match c.padding {
            PaddingConfig2d::Valid => (0, 0, 0, 0),
            PaddingConfig2d::Explicit(t, l, b, r) => (t, l, b, r),
            PaddingConfig2d::Same => panic!("Same padding is not used by OD-SSD"),
        };
        let [sh, sw] = c.stride;
        let out = out_name
            .map(str::to_string)
            .unwrap_or_else(|| self.name("conv"));
        let refs: Vec<&str> = inputs.iter().map(String::as_str).collect();
        self.node(
            "Conv",
            &refs,
            &out,
            vec![
                attribute("kernel_shape", Attr::Ints(&[kh as i64, kw as i64])),
                attribute("strides", Attr::Ints(&[sh as i64, sw as i64])),
                attribute(
                    "pads",
                    Attr::Ints(&[pt as i64, pl as i64, pb as i64, pr as i64]),
                ),
                attribute(
                    "dilations",
                    Attr::Ints(&[c.dilation[0] as i64, c.dilation[1] as i64]),
                ),
                attribute("group", Attr::Int(c.groups as i64)),
            ],
        );
        let oh = (s[1] + pt + pb - c.dilation[0] * (kh - 1) - 1) / sh + 1;
        let ow = (s[2] + pl + pr - c.dilation[1] * (kw - 1) - 1) / sw + 1;
        let shape = [cout, oh, ow];
        self.info(&out, shape);
        (out, shape)
    }

    fn conv_bn(&mut self, x: &str, s: Shape, c: &ConvBn) -> (String, Shape) {
        assert!(c.bn.is_none(), "export needs a BatchNorm-folded network");
        let (y, shape) = self.conv(x, s, &c.conv, None);
        if !c.relu {
            return (y, shape);
        }
        let out = self.name("relu");
        self.node("Relu", &[&y], &out, vec![]);
        self.info(&out, shape);
        (out, shape)
    }

    fn pool(&mut self, x: &str, s: Shape) -> (String, Shape) {
        let out = self.name("pool");
        self.node(
            "MaxPool",
            &[x],
            &out,
            vec![
                attribute("kernel_shape", Attr::Ints(&[3, 3])),
                attribute("strides", Attr::Ints(&[2, 2])),
                attribute("pads", Attr::Ints(&[0, 0, 0, 0])),
                attribute("ceil_mode", Attr::Int(1)),
            ],
        );
        // ceil mode without padding: ceil((n - 3) / 2) + 1
        let o = |n: usize| (n - 3).div_ceil(2) + 1;
        let shape = [s[0], o(s[1]), o(s[2])];
        self.info(&out, shape);
        (out, shape)
    }

    fn concat(&mut self, xs: &[&str], shape: Shape) -> String {
        let out = self.name("concat");
        self.node("Concat", xs, &out, vec![attribute("axis", Attr::Int(1))]);
        self.info(&out, shape);
        out
    }

    /// The fold: top half's channels, then the bottom half's (a Split into two equal halves along
    /// the height, so that it holds at any input size).
    fn fold(&mut self, x: &str, s: Shape) -> (String, Shape) {
        assert!(s[1] % 2 == 0, "fold needs an even map height, got {}", s[1]);
        let h = s[1] / 2;
        let (top, bottom) = (self.name("top"), self.name("bottom"));
        self.node_outputs(
            "Split",
            &[x],
            &[&top, &bottom],
            vec![attribute("axis", Attr::Int(2))],
        );
        let shape = [2 * s[0], h, s[2]];
        self.info(&top, [s[0], h, s[2]]);
        self.info(&bottom, [s[0], h, s[2]]);
        (self.concat(&[&top, &bottom], shape), shape)
    }
}

/// Names of the graph's input and outputs.
pub const INPUT: &str = "image";
pub fn conf_name(k: usize) -> String {
    format!("conf_{k}")
}
pub fn loc_name(k: usize) -> String {
    format!("loc_{k}")
}

/// Serialise `net` (BatchNorm folded: [`OdSsd::fuse_batchnorm`]) as an ONNX model of the preset's
/// input size.
pub fn export(net: &OdSsd, meta: &ModelMeta) -> Vec<u8> {
    export_sized(net, meta, false)
}

/// [`export`] with the input's height and width left free (`height` = twice the eye height,
/// `width`), for the zoomed pass on ONNX Runtime; the head outputs' sizes are free too.
pub fn export_any_size(net: &OdSsd, meta: &ModelMeta) -> Vec<u8> {
    export_sized(net, meta, true)
}

/// The metadata entry that says an exported graph takes any input size.
pub const ANY_SIZE_KEY: &str = "input_size";

/// The steps: the network's layers ([`emit_maps`]), its heads ([`emit_heads`]), the graph
/// message ([`graph_message`]) and the model around it with odisp's metadata
/// ([`model_message`]).
fn export_sized(net: &OdSsd, meta: &ModelMeta, any_size: bool) -> Vec<u8> {
    let p = &meta.preset;
    let mut g = Graph {
        nodes: Vec::new(),
        inits: Vec::new(),
        infos: Vec::new(),
        next: 0,
    };
    let s0: Shape = [3, 2 * p.eye_height as usize, p.eye_width as usize];
    let maps = emit_maps(&mut g, net, s0);
    let outputs = emit_heads(&mut g, net, &maps, any_size);
    let graph = graph_message(g, &p.name, s0, maps.len(), outputs, any_size);
    model_message(graph, meta, any_size)
}

/// The base, the fold and the extra layers: the feature maps the heads read, with their shapes.
fn emit_maps(g: &mut Graph, net: &OdSsd, s0: Shape) -> Vec<(String, Shape)> {
    let fire = |g: &mut Graph, x: &str, s: Shape, f: &crate::model::Fire| -> (String, Shape) {
        let (sq, ss) = g.conv_bn(x, s, &f.squeeze);
        let (e1, s1) = g.conv_bn(&sq, ss, &f.expand1);
        let (e3, s3) = g.conv_bn(&sq, ss, &f.expand3);
        let shape = [s1[0] + s3[0], s1[1], s1[2]];
        (g.concat(&[&e1, &e3], shape), shape)
    };
    let mut maps: Vec<(String, Shape)> = Vec::new();
    let (x, s) = g.conv_bn(INPUT, s0, &net.conv1);
    let (mut x, mut s) = g.pool(&x, s);
    for f in &net.fires_s4 {
        (x, s) = fire(g, &x, s, f);
    }
    (x, s) = g.pool(&x, s);
    for f in &net.fires_s8 {
        (x, s) = fire(g, &x, s, f);
    }
    if net.fold_at_8 {
        (x, s) = g.fold(&x, s);
        maps.push((x.clone(), s));
    }
    (x, s) = g.pool(&x, s);
    for f in &net.fires_s16 {
        (x, s) = fire(g, &x, s, f);
    }
    if !net.fold_at_8 {
        (x, s) = g.fold(&x, s);
    }
    maps.push((x.clone(), s));
    for e in &net.extras {
        (x, s) = g.conv_bn(&x, s, &e.reduce);
        (x, s) = g.conv_bn(&x, s, &e.depthwise);
        (x, s) = g.conv_bn(&x, s, &e.pointwise);
        maps.push((x.clone(), s));
    }
    maps
}

/// Each map's class and regression heads, named `conf_K` / `loc_K`; their output descriptions
/// (sizes free with `any_size`).
fn emit_heads(g: &mut Graph, net: &OdSsd, maps: &[(String, Shape)], any_size: bool) -> Vec<Msg> {
    let mut outputs = Vec::new();
    for (k, ((m, ms), h)) in maps.iter().zip(&net.heads).enumerate() {
        let (c, cs) = g.conv_bn(m, *ms, &h.conf_dw);
        let (cname, lname) = (conf_name(k), loc_name(k));
        let (_, co) = g.conv(&c, cs, &h.conf, Some(&cname));
        let (l, ls) = g.conv_bn(m, *ms, &h.loc_dw);
        let (_, lo) = g.conv(&l, ls, &h.loc, Some(&lname));
        if any_size {
            let (mh, mw) = (format!("map{k}_height"), format!("map{k}_width"));
            for (n, c) in [(&cname, co[0]), (&lname, lo[0])] {
                outputs.push(value_info_dims(
                    n,
                    &[Dim::Fixed(1), Dim::Fixed(c), Dim::Free(&mh), Dim::Free(&mw)],
                ));
            }
        } else {
            outputs.push(value_info(&cname, &[1, co[0], co[1], co[2]]));
            outputs.push(value_info(&lname, &[1, lo[0], lo[1], lo[2]]));
        }
    }
    outputs
}

/// The GraphProto: nodes, initialisers, the input and outputs, and the intermediate shapes
/// (at the preset's size only).
fn graph_message(
    g: Graph,
    preset: &str,
    s0: Shape,
    n_maps: usize,
    outputs: Vec<Msg>,
    any_size: bool,
) -> Msg {
    // output names are also in value_info from conv(); drop those duplicates
    let out_names: Vec<String> = (0..n_maps)
        .flat_map(|k| [conf_name(k), loc_name(k)])
        .collect();
    let mut graph = Msg::default();
    for n in g.nodes {
        graph.msg(1, n);
    }
    graph.str(2, &format!("odisp_{preset}"));
    for t in g.inits {
        graph.msg(5, t);
    }
    graph.str(
        10,
        "OD-SSD (Object Disparity SSD): input the stacked stereo pair (left eye on top), normalised as (x - mean) / scale; outputs per feature map: class scores conf_K [1, anchors*(classes+1), h, w] and regression loc_K [1, anchors*6, h, w] (cx, cy, w, h, dx, dy per anchor), before softmax and decoding",
    );
    if any_size {
        let dims = [
            Dim::Fixed(1),
            Dim::Fixed(s0[0]),
            Dim::Free("height"),
            Dim::Free("width"),
        ];
        graph.msg(11, value_info_dims(INPUT, &dims));
    } else {
        graph.msg(11, value_info(INPUT, &[1, s0[0], s0[1], s0[2]]));
    }
    for o in outputs {
        graph.msg(12, o);
    }
    // the intermediate shapes hold at the preset's size only
    let infos = if any_size { Vec::new() } else { g.infos };
    for v in infos {
        // value_info for intermediate values only
        let is_output = out_names.iter().any(|n| {
            let mut probe = Msg::default();
            probe.str(1, n);
            v.0.starts_with(&probe.0)
        });
        if !is_output {
            graph.msg(13, v);
        }
    }
    graph
}

/// The ModelProto around `graph`: IR version, producer, opset 13, and odisp's metadata (the
/// model header, preset, classes, normalisation, input size).
fn model_message(graph: Msg, meta: &ModelMeta, any_size: bool) -> Vec<u8> {
    let p = &meta.preset;
    let mut model = Msg::default();
    model.int(1, 8);
    model.str(2, "odisp");
    model.str(3, env!("CARGO_PKG_VERSION"));
    model.int(5, 1);
    model.str(
        6,
        &format!("odisp {} model, classes {}", p.name, meta.classes.join(",")),
    );
    model.msg(7, graph);
    let mut opset = Msg::default();
    opset.str(1, "");
    opset.int(2, 13);
    model.msg(8, opset);
    let meta_json = serde_json::to_string(meta).expect("meta serialises");
    for (k, v) in [
        ("odisp", meta_json),
        ("preset", p.name.clone()),
        ("classes", meta.classes.join(",")),
        (
            "normalisation",
            format!(
                "(x - {}) / {}",
                meta.normalisation.mean, meta.normalisation.scale
            ),
        ),
        (
            ANY_SIZE_KEY,
            if any_size { "any" } else { "fixed" }.to_string(),
        ),
    ] {
        let mut e = Msg::default();
        e.str(1, k);
        e.str(2, &v);
        model.msg(14, e);
    }
    model.0
}
