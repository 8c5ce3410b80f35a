//! An exported policy as an ONNX model, encoded by hand ([`crate::proto`]) from onnx.proto3:
//! `ModelProto { ir_version = 1; producer_name = 2; producer_version = 3; graph = 7;
//! opset_import = 8; metadata_props = 14; }`, `GraphProto { node = 1; name = 2;
//! initializer = 5; input = 11; output = 12; }`, `NodeProto { input = 1; output = 2; name = 3;
//! op_type = 4; }`, `TensorProto { dims = 1; data_type = 2; name = 8; raw_data = 9; }`,
//! `ValueInfoProto { name = 1; type = 2; }`, `TypeProto { tensor_type = 1; }`,
//! `TypeProto.Tensor { elem_type = 1; shape = 2; }`, `TensorShapeProto { dim = 1; }`,
//! `Dimension { dim_value = 1; dim_param = 2; }`.
//!
//! The graph, in float32, input `obs` `[N, obs_dim]`, output `action` `[N, act_dim]`:
//!
//! ```text
//! z = Clip((obs − obs_mean) / obs_std, −clip, clip)     the observation normaliser
//! h_i = act(h_{i−1} @ W_i + b_i), h_0 = z               hidden layers (Tanh or Relu)
//! mean = h_{L−1} @ W_L + b_L                            the policy's mean action
//! action = Min(Max(mean, action_low), action_high)      the control range, as walker eval applies it
//! ```
//!
//! Opset 13 and IR version 7 (ONNX 1.8): every op here has had its current form since then, so
//! any runtime from 2020 on runs it.

use crate::export::PolicyExport;
use crate::nn::Activation;
use crate::proto::Proto;

const IR_VERSION: i64 = 7;
const OPSET: i64 = 13;
/// `TensorProto.DataType.FLOAT`.
const FLOAT: i64 = 1;

/// The ONNX model of an exported policy.
pub(crate) fn model_bytes(p: &PolicyExport) -> Vec<u8> {
    let mut g = Graph::default();
    let (od, ad) = (p.obs_dim(), p.act_dim());
    g.init("obs_mean", &[od], &p.obs_mean);
    g.init("obs_std", &[od], &p.obs_std);
    g.init("obs_clip_low", &[], &[-p.obs_clip]);
    g.init("obs_clip_high", &[], &[p.obs_clip]);
    g.node("Sub", &["obs", "obs_mean"], "obs_centered");
    g.node("Div", &["obs_centered", "obs_std"], "obs_scaled");
    g.node(
        "Clip",
        &["obs_scaled", "obs_clip_low", "obs_clip_high"],
        "h0",
    );
    let last = p.layers.len() - 1;
    let mut x = "h0".to_string();
    for (i, l) in p.layers.iter().enumerate() {
        let (w, b) = (format!("policy.l{i}.weight"), format!("policy.l{i}.bias"));
        g.init(&w, &[l.n_in, l.n_out], &l.weight);
        g.init(&b, &[l.n_out], &l.bias);
        let mm = format!("l{i}.matmul");
        g.node("MatMul", &[&x, &w], &mm);
        let pre = if i == last {
            "mean".to_string()
        } else {
            format!("l{i}.pre")
        };
        g.node("Add", &[&mm, &b], &pre);
        x = if i == last {
            pre
        } else {
            let op = match p.activation {
                Activation::Tanh => "Tanh",
                Activation::Relu => "Relu",
            };
            let h = format!("h{}", i + 1);
            g.node(op, &[&pre], &h);
            h
        };
    }
    g.init("action_low", &[ad], &p.action_low);
    g.init("action_high", &[ad], &p.action_high);
    g.node("Max", &["mean", "action_low"], "mean_above_low");
    g.node("Min", &["mean_above_low", "action_high"], "action");

    let mut graph = Proto::new();
    for n in &g.nodes {
        graph.message(1, n);
    }
    graph.str(2, "walker_policy");
    for t in &g.inits {
        graph.message(5, t);
    }
    graph.message(11, &value_info("obs", od));
    graph.message(12, &value_info("action", ad));

    let mut m = Proto::new();
    m.int(1, IR_VERSION)
        .str(2, "walker")
        .str(3, env!("CARGO_PKG_VERSION"))
        .message(7, &graph)
        .message(8, Proto::new().str(1, "").int(2, OPSET));
    for (k, v) in &p.meta {
        m.message(14, Proto::new().str(1, k).str(2, v));
    }
    m.into_bytes()
}

#[derive(Default)]
struct Graph {
    nodes: Vec<Proto>,
    inits: Vec<Proto>,
}

impl Graph {
    fn node(&mut self, op: &str, inputs: &[&str], output: &str) {
        let mut n = Proto::new();
        for i in inputs {
            n.str(1, i);
        }
        n.str(2, output).str(3, output).str(4, op);
        self.nodes.push(n);
    }

    /// A float32 initializer (weights and constants), stored as little-endian raw data.
    fn init(&mut self, name: &str, dims: &[usize], data: &[f32]) {
        assert_eq!(dims.iter().product::<usize>(), data.len(), "{name}: shape");
        let mut t = Proto::new();
        for &d in dims {
            t.int(1, d as i64);
        }
        let raw: Vec<u8> = data.iter().flat_map(|x| x.to_le_bytes()).collect();
        t.int(2, FLOAT).str(8, name).bytes(9, &raw);
        self.inits.push(t);
    }
}

/// A float32 `[N, width]` graph input or output, `N` a symbolic batch size.
fn value_info(name: &str, width: usize) -> Proto {
    let mut shape = Proto::new();
    shape.message(1, Proto::new().str(2, "N"));
    shape.message(1, Proto::new().int(1, width as i64));
    let mut tensor = Proto::new();
    tensor.int(1, FLOAT).message(2, &shape);
    let mut ty = Proto::new();
    ty.message(1, &tensor);
    let mut v = Proto::new();
    v.str(1, name).message(2, &ty);
    v
}
