//! The training step (forward, MultiBox loss with hard-negative mining, backward, AdamW), timed
//! stage by stage: [`crate::train::train`] runs it, and `odisp bench --train` reports its times.
//!
//! Each stage ends with a device sync, so asynchronous backends (CUDA, wgpu, libtorch on a GPU)
//! are charged to the stage that queued the work; on the CPU backends every op is eager and the
//! sync costs nothing.

use std::time::{Duration, Instant};

use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor, TensorData};

use crate::loss::{multibox_loss, LossConfig};
use crate::model::OdSsd;
use crate::train::Batch;

/// One timed step, stage by stage.
#[derive(Debug, Clone, Copy, Default)]
pub struct StepTimes {
    /// Host batch to device tensor.
    pub upload: Duration,
    pub forward: Duration,
    /// Flattening, log-softmax, mining, targets and the loss terms (reads the loss value back).
    pub loss: Duration,
    pub backward: Duration,
    /// Gradient collection and the AdamW update (with clipping where the config asks).
    pub optimizer: Duration,
    /// The loss value of this step.
    pub loss_value: f32,
    /// Positive priors in the batch.
    pub positives: usize,
    /// Mean IoU of the positives' predicted boxes (with IoU-aware class targets only).
    pub positive_iou: Option<f32>,
}

impl StepTimes {
    pub fn total(&self) -> Duration {
        self.upload + self.forward + self.loss + self.backward + self.optimizer
    }
}

fn sync(device: &Device) {
    // A failed sync surfaces again at the next read-back; timing needs no error path.
    let _ = device.sync();
}

/// Run one training step on `batch` and time each stage. `device` is the autodiff device the
/// network lives on; `stacked` is `(2H, W)`, the stacked input's size. The caller checks
/// `loss_value` (a non-finite loss leaves non-finite weights).
#[allow(clippy::too_many_arguments)]
pub fn timed_step(
    net: OdSsd,
    optim: &mut ModuleOptimizer,
    batch: Batch,
    stacked: (usize, usize),
    anchors: usize,
    loss_cfg: &LossConfig,
    lr: f64,
    device: &Device,
) -> (OdSsd, StepTimes) {
    let (h2, w) = stacked;
    let mut t = StepTimes::default();
    let t0 = Instant::now();
    let x = Tensor::<4>::from_data(TensorData::new(batch.input, [batch.n, 3, h2, w]), device);
    sync(device);
    let t1 = Instant::now();
    let outs = net.forward(x);
    sync(device);
    let t2 = Instant::now();
    let loss = multibox_loss(&outs, &batch.targets, anchors, loss_cfg, device);
    t.loss_value = loss.total.clone().into_scalar();
    t.positives = loss.positives;
    t.positive_iou = loss.positive_iou;
    let t3 = Instant::now();
    let grads = loss.total.backward();
    sync(device);
    let t4 = Instant::now();
    let grads = GradientsParams::from_grads(grads, &net);
    let net = optim.step(lr, net, grads);
    sync(device);
    let t5 = Instant::now();
    t.upload = t1 - t0;
    t.forward = t2 - t1;
    t.loss = t3 - t2;
    t.backward = t4 - t3;
    t.optimizer = t5 - t4;
    (net, t)
}
