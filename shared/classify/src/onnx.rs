//! Inference through ONNX Runtime, loaded at run time (`ort`, `load-dynamic`).
//!
//! The library is the one of the `onnxruntime` wheel on PyPI, installed by the
//! project's set-up into `.skywatch/onnxruntime/`. One ONNX Runtime environment
//! exists per process; it is created by the first model loaded.

use std::path::Path;
use std::sync::OnceLock;

use ort::environment::Environment;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use skywatch_contract::NUM_CLASSES;

use crate::model::{preprocess, softmax, ModelError, ModelSpec, METADATA_KEY};

/// Where the set-up puts the library, relative to the project root.
pub const DEFAULT_LIBRARY: &str = ".skywatch/onnxruntime/libonnxruntime.so.1.31.1";

static ENV: OnceLock<Result<(String, Environment), String>> = OnceLock::new();

fn environment(lib: &Path) -> Result<&'static Environment, ModelError> {
    let shown = lib.display().to_string();
    if !lib.is_file() {
        return Err(ModelError::LibraryMissing {
            path: shown,
            hint: "run `launch/skywatch setup` (it installs the library of the onnxruntime \
                   wheel into .skywatch/onnxruntime/), or set classifier.onnxruntime"
                .into(),
        });
    }
    let made = ENV.get_or_init(|| {
        let builder = ort::init_from(lib).map_err(|e| e.to_string())?;
        builder
            .with_name("skywatch")
            .build()
            .map(|env| (shown.clone(), env))
            .map_err(|e| e.to_string())
    });
    match made {
        Ok((path, env)) if *path == shown => Ok(env),
        Ok((path, _)) => Err(ModelError::LibraryUnusable {
            path: shown,
            reason: format!("this process already loaded ONNX Runtime from {path}"),
        }),
        Err(reason) => Err(ModelError::LibraryUnusable {
            path: shown,
            reason: reason.clone(),
        }),
    }
}

fn inference_error(model: &str, reason: impl std::fmt::Display) -> ModelError {
    ModelError::Inference {
        model: model.to_string(),
        reason: reason.to_string(),
    }
}

/// A loaded model with its contract and its input buffer.
pub struct OnnxClassifier {
    session: Session,
    spec: ModelSpec,
    map: [usize; NUM_CLASSES],
    name: String,
    max_batch: usize,
    input: Vec<f32>,
    raw: Vec<f32>,
}

fn tensor_dims(v: &ValueType) -> Option<(TensorElementType, Vec<i64>)> {
    Some((
        v.tensor_type()?,
        v.tensor_shape()?.iter().copied().collect(),
    ))
}

impl OnnxClassifier {
    /// Loads `model` with ONNX Runtime from `library`, `threads` intra-op threads,
    /// batches of at most `max_batch` snapshots. Checks the model's contract
    /// (metadata) against its graph.
    pub fn load(
        library: &Path,
        model: &Path,
        threads: usize,
        max_batch: usize,
    ) -> Result<Self, ModelError> {
        let name = model.display().to_string();
        if !model.is_file() {
            return Err(ModelError::ModelMissing(name));
        }
        let env = environment(library)?;
        let contract = |reason: String| ModelError::Contract {
            model: name.clone(),
            reason,
        };
        let session = Session::builder(env)
            .and_then(|b| Ok(b.with_intra_threads(threads.max(1))?))
            .and_then(|b| Ok(b.with_inter_threads(1)?))
            // No CPU arena and no memory pattern: the batch size varies per call and
            // an arena keeps every high-water mark for the life of the process (RSS
            // stepped up over a 30-minute soak); plain allocations are returned.
            .and_then(|b| Ok(b.with_memory_pattern(false)?))
            .and_then(|b| {
                Ok(b.with_execution_providers([ort::ep::CPU::default()
                    .with_arena_allocator(false)
                    .build()])?)
            })
            .and_then(|mut b| b.commit_from_file(model))
            .map_err(|e| contract(format!("cannot load: {e}")))?;
        let json = session
            .metadata()
            .ok()
            .and_then(|m| m.custom(METADATA_KEY))
            .ok_or_else(|| {
                contract(format!(
                    "no '{METADATA_KEY}' metadata: the input contract (size, channels, \
                     normalisation, classes) must be recorded with the model"
                ))
            })?;
        let spec = ModelSpec::from_json(&name, &json)?;
        let map = spec.class_map(&name)?;
        if session.inputs().len() != 1 || session.outputs().is_empty() {
            return Err(contract(format!(
                "{} inputs and {} outputs; expected 1 image input and a class output",
                session.inputs().len(),
                session.outputs().len()
            )));
        }
        let (ty, dims) = tensor_dims(session.inputs()[0].dtype())
            .ok_or_else(|| contract("input is not a tensor".into()))?;
        let (c, h, w) = (spec.channels as i64, spec.height as i64, spec.width as i64);
        let want = if spec.layout == "nchw" {
            [c, h, w]
        } else {
            [h, w, c]
        };
        let fits = dims.len() == 4 && dims[1..].iter().zip(want).all(|(&d, x)| d == x || d < 0);
        if ty != TensorElementType::Float32 || !fits {
            return Err(contract(format!(
                "graph input is {ty:?} {dims:?}, the metadata says f32 [N, {}] ({})",
                want.map(|v| v.to_string()).join(", "),
                spec.layout
            )));
        }
        let max_batch = if dims[0] > 0 {
            dims[0] as usize
        } else {
            max_batch.max(1)
        };
        let (oty, odims) = tensor_dims(session.outputs()[0].dtype())
            .ok_or_else(|| contract("output is not a tensor".into()))?;
        if oty != TensorElementType::Float32 || odims.len() != 2 || odims[1] != NUM_CLASSES as i64 {
            return Err(contract(format!(
                "graph output is {oty:?} {odims:?}; expected f32 [N, {NUM_CLASSES}]"
            )));
        }
        let len = spec.input_len();
        Ok(Self {
            session,
            map,
            name,
            max_batch,
            input: vec![0.0; len * max_batch],
            raw: vec![0.0; NUM_CLASSES * max_batch],
            spec,
        })
    }

    /// Runs one largest batch and one single crop, so ONNX Runtime allocates its
    /// buffers for every batch size now, not on the first busy moment (the
    /// resident size stays flat afterwards).
    pub fn warm_up(&mut self) -> Result<(), ModelError> {
        let side = self.spec.width.max(self.spec.height);
        let crop = vec![128u8; (side * side) as usize];
        let mut out = Vec::with_capacity(self.max_batch);
        for n in [self.max_batch, 1] {
            self.classify_each(n, |_| (&crop[..], side, side), &mut out)?;
        }
        Ok(())
    }

    /// The model's input contract.
    pub fn spec(&self) -> &ModelSpec {
        &self.spec
    }

    /// Largest batch one call takes.
    pub fn max_batch(&self) -> usize {
        self.max_batch
    }

    /// Classifies gray crops `(pixels, width, height)`; writes one probability
    /// array per crop, in [`skywatch_contract::ObjectClass`] order, into `out`
    /// (cleared first). A crop too small for its size is an error. A crop whose
    /// model output is not finite (NaN, infinity) gets all zeros: no class.
    pub fn classify(
        &mut self,
        crops: &[(&[u8], u32, u32)],
        out: &mut Vec<[f32; NUM_CLASSES]>,
    ) -> Result<(), ModelError> {
        self.classify_each(crops.len(), |i| crops[i], out)
    }

    /// [`Self::classify`] over `n` crops given by `crop(i)` (no list to build).
    pub fn classify_each<'a>(
        &mut self,
        n_total: usize,
        crop: impl Fn(usize) -> (&'a [u8], u32, u32),
        out: &mut Vec<[f32; NUM_CLASSES]>,
    ) -> Result<(), ModelError> {
        out.clear();
        let len = self.spec.input_len();
        for first in (0..n_total).step_by(self.max_batch) {
            let n = (n_total - first).min(self.max_batch);
            for i in 0..n {
                let (px, w, h) = crop(first + i);
                if !preprocess(px, w, h, &self.spec, &mut self.input[i * len..][..len]) {
                    return Err(inference_error(
                        &self.name,
                        format!("crop {w}x{h} with {} bytes", px.len()),
                    ));
                }
            }
            let (c, h, w) = (
                self.spec.channels as usize,
                self.spec.height as usize,
                self.spec.width as usize,
            );
            let shape = if self.spec.layout == "nchw" {
                [n, c, h, w]
            } else {
                [n, h, w, c]
            };
            let name = &self.name;
            let tensor = TensorRef::from_array_view((shape, &self.input[..n * len]))
                .map_err(|e| inference_error(name, e))?;
            let outputs = self
                .session
                .run(ort::inputs![tensor])
                .map_err(|e| inference_error(name, e))?;
            let value = outputs
                .values()
                .next()
                .ok_or_else(|| inference_error(name, "no output"))?;
            let (_, data) = value
                .try_extract_tensor::<f32>()
                .map_err(|e| inference_error(name, e))?;
            if data.len() < n * NUM_CLASSES {
                return Err(inference_error(
                    name,
                    format!("{} output values for {n} crops", data.len()),
                ));
            }
            self.raw[..n * NUM_CLASSES].copy_from_slice(&data[..n * NUM_CLASSES]);
            drop(outputs);
            for row in self.raw[..n * NUM_CLASSES].chunks_exact_mut(NUM_CLASSES) {
                let mut p = [0.0f32; NUM_CLASSES];
                // A row with any value not finite says nothing: all zeros, which
                // no fusion takes as a class (see `classify_each`).
                if row.iter().any(|v| !v.is_finite()) {
                    out.push(p);
                    continue;
                }
                if self.spec.output == "logits" {
                    softmax(row);
                }
                for (i, v) in row.iter().enumerate() {
                    p[self.map[i]] = v.max(0.0);
                }
                let s: f32 = p.iter().sum();
                if s > 0.0 {
                    p.iter_mut().for_each(|v| *v /= s);
                }
                out.push(p);
            }
        }
        Ok(())
    }
}

/// The classifier as a check of single boxes of a frame: the probability that a
/// box shows a target (aircraft, drone or bird) rather than cloud or clutter. The
/// box is cropped as the snapshots are ([`crate::crop_rect`], [`crate::copy_crop`]
/// with the policy's margin and sides), into a buffer kept between calls.
pub struct TargetCheck {
    classifier: OnnxClassifier,
    margin: f32,
    min_side: u32,
    max_side: u32,
    crop: Vec<u8>,
    out: Vec<[f32; NUM_CLASSES]>,
}

impl TargetCheck {
    /// A check cropping candidates as `policy` crops snapshots.
    pub fn new(classifier: OnnxClassifier, policy: &crate::SnapshotPolicy) -> Self {
        let side = policy.max_side.max(1) as usize;
        Self {
            classifier,
            margin: policy.margin,
            min_side: policy.min_side,
            max_side: policy.max_side.max(1),
            crop: vec![0; side * side],
            out: Vec::with_capacity(1),
        }
    }

    /// 1 − P(cloud) of the crop around `bbox` (`[left, top, width, height]`) of a
    /// gray frame; `Ok(None)` when the box lies outside the frame or the frame
    /// buffer is too small for its size.
    pub fn target_probability(
        &mut self,
        frame: &[u8],
        (width, height, stride): (u32, u32, usize),
        bbox: [f32; 4],
    ) -> Result<Option<f32>, ModelError> {
        let Some(rect) = crate::crop_rect(bbox, (width, height), self.margin, self.min_side) else {
            return Ok(None);
        };
        let Some((cw, ch)) = crate::copy_crop(
            frame,
            width,
            height,
            stride,
            rect,
            self.max_side,
            &mut self.crop,
        ) else {
            return Ok(None);
        };
        let crop = &self.crop[..(cw * ch) as usize];
        self.classifier
            .classify_each(1, |_| (crop, cw, ch), &mut self.out)?;
        let cloud = skywatch_contract::ObjectClass::Cloud as usize;
        Ok(self.out.first().map(|p| 1.0 - p[cloud]))
    }
}
