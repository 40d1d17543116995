//! The input contract of a classification model and its pre-processing.
//!
//! A model carries its contract in the ONNX metadata under [`METADATA_KEY`], as
//! JSON: input size, channels, normalisation and the class order of its output.
//! Nothing about a model's input is hard-coded in skywatch: a model trained at
//! another size, with another normalisation or another class order works as is;
//! one without the metadata, or whose graph disagrees with it, is refused.

use serde::{Deserialize, Serialize};
use skywatch_contract::{ObjectClass, NUM_CLASSES};

/// Metadata key of the input contract in the ONNX model.
pub const METADATA_KEY: &str = "skywatch.input";

/// Errors of a model or its contract.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The model file is not there (its path).
    #[error("{0}: no such model file")]
    ModelMissing(String),
    /// The ONNX Runtime library is not there.
    #[error("ONNX Runtime library {path} not found: {hint}")]
    LibraryMissing {
        /// Where it was looked for.
        path: String,
        /// How to get it.
        hint: String,
    },
    /// The ONNX Runtime library is there but cannot be loaded.
    #[error("ONNX Runtime library {path} could not be used: {reason}")]
    LibraryUnusable {
        /// The library.
        path: String,
        /// What loading it said.
        reason: String,
    },
    /// A model's calibration file cannot be used.
    #[error("{file}: {reason}")]
    Calibration {
        /// The calibration file.
        file: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The model lacks its input contract or disagrees with it.
    #[error("{model}: {reason}")]
    Contract {
        /// The model file.
        model: String,
        /// What is missing or wrong.
        reason: String,
    },
    /// Running the model failed.
    #[error("{model}: inference failed: {reason}")]
    Inference {
        /// The model file.
        model: String,
        /// What ONNX Runtime said.
        reason: String,
    },
}

/// What the model expects and what it outputs (JSON in the model's metadata).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// Input width, px.
    pub width: u32,
    /// Input height, px.
    pub height: u32,
    /// 1 (gray) or 3 (the gray crop repeated in each channel).
    pub channels: u32,
    /// Tensor layout of the input: `nchw` or `nhwc`.
    pub layout: String,
    /// Per channel: value = (pixel / 255 − mean) / std.
    pub mean: Vec<f32>,
    /// Per channel, see `mean`.
    pub std: Vec<f32>,
    /// Class name of each output, in output order (names of [`ObjectClass`]).
    pub classes: Vec<String>,
    /// `probabilities` (softmax in the graph) or `logits`.
    pub output: String,
    /// Free text: backbone, training data (shown in logs).
    #[serde(default)]
    pub description: String,
    /// How the boxes the model's training crops were cut around relate to an
    /// object's own extent (labels are often drawn with a margin): the sky
    /// search's checks crop the tracked object's box redrawn so, whatever
    /// boxes the tracker stage reports (the snapshots crop the object's box as
    /// it is, the crops the model's calibration was fitted on). Absent: the
    /// object's box as it is.
    #[serde(default)]
    pub crop_box: CropBox,
}

/// A box redrawn about its centre: `w' = scale·w + pad_px`, the same for the
/// height (`skywatch_vision::camera::BoxConvention` applies it).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CropBox {
    /// Factor on the object's width and height.
    pub scale: f32,
    /// Added to the scaled width and height, px.
    pub pad_px: f32,
}

impl Default for CropBox {
    fn default() -> Self {
        Self {
            scale: 1.0,
            pad_px: 0.0,
        }
    }
}

impl ModelSpec {
    /// Parses and checks the JSON contract.
    pub fn from_json(model: &str, json: &str) -> Result<Self, ModelError> {
        let spec: ModelSpec = serde_json::from_str(json).map_err(|e| ModelError::Contract {
            model: model.into(),
            reason: format!("metadata {METADATA_KEY}: {e}"),
        })?;
        spec.check(model)?;
        Ok(spec)
    }

    /// Checks the values for consistency.
    pub fn check(&self, model: &str) -> Result<(), ModelError> {
        let bad = |reason: String| {
            Err(ModelError::Contract {
                model: model.into(),
                reason,
            })
        };
        if !(8..=1024).contains(&self.width) || !(8..=1024).contains(&self.height) {
            return bad(format!(
                "input {}x{} outside 8..=1024",
                self.width, self.height
            ));
        }
        if self.channels != 1 && self.channels != 3 {
            return bad(format!(
                "{} input channels (1 or 3 supported)",
                self.channels
            ));
        }
        if self.layout != "nchw" && self.layout != "nhwc" {
            return bad(format!("layout '{}' (nchw or nhwc)", self.layout));
        }
        let c = self.channels as usize;
        if self.mean.len() != c || self.std.len() != c {
            return bad(format!("mean and std need {c} values each"));
        }
        if self.std.iter().any(|s| !(s.is_finite() && *s > 0.0))
            || self.mean.iter().any(|m| !m.is_finite())
        {
            return bad("std must be > 0 and mean finite".into());
        }
        if self.output != "probabilities" && self.output != "logits" {
            return bad(format!(
                "output '{}' (probabilities or logits)",
                self.output
            ));
        }
        let c = self.crop_box;
        let scale_ok = c.scale.is_finite() && (0.1..=10.0).contains(&c.scale);
        let pad_ok = c.pad_px.is_finite() && (-64.0..=256.0).contains(&c.pad_px);
        if !(scale_ok && pad_ok) {
            return bad(format!(
                "crop_box scale {} (0.1..=10) and pad_px {} (-64..=256)",
                c.scale, c.pad_px
            ));
        }
        self.class_map(model)?;
        Ok(())
    }

    /// For each output index, the [`ObjectClass`] index it stands for. Every class
    /// must be present exactly once.
    pub fn class_map(&self, model: &str) -> Result<[usize; NUM_CLASSES], ModelError> {
        let mut map = [usize::MAX; NUM_CLASSES];
        if self.classes.len() != NUM_CLASSES {
            return Err(ModelError::Contract {
                model: model.into(),
                reason: format!(
                    "{} classes {:?}; expected the {NUM_CLASSES} of aircraft, drone, bird, cloud",
                    self.classes.len(),
                    self.classes
                ),
            });
        }
        let mut seen = [false; NUM_CLASSES];
        for (out_i, name) in self.classes.iter().enumerate() {
            let Some(c) = ObjectClass::ALL.iter().find(|c| c.name() == name) else {
                return Err(ModelError::Contract {
                    model: model.into(),
                    reason: format!("unknown class '{name}'"),
                });
            };
            let ci = *c as usize;
            if seen[ci] {
                return Err(ModelError::Contract {
                    model: model.into(),
                    reason: format!("class '{name}' twice"),
                });
            }
            seen[ci] = true;
            map[out_i] = ci;
        }
        Ok(map)
    }

    /// Number of f32 values of one input.
    pub fn input_len(&self) -> usize {
        (self.width * self.height * self.channels) as usize
    }
}

/// Resizes a gray crop to the model's input (bilinear, pixel centres aligned as
/// in `torch.nn.functional.interpolate(mode="bilinear", align_corners=False)`)
/// and normalises it into `out` (`spec.input_len()` values, in `spec.layout`).
/// Returns `false` (and leaves `out` alone) when the crop or `out` is too small.
pub fn preprocess(crop: &[u8], cw: u32, ch: u32, spec: &ModelSpec, out: &mut [f32]) -> bool {
    let (cw, ch) = (cw as usize, ch as usize);
    let (w, h, c) = (
        spec.width as usize,
        spec.height as usize,
        spec.channels as usize,
    );
    if cw == 0 || ch == 0 || crop.len() < cw * ch || out.len() < w * h * c {
        return false;
    }
    let axis = |dst: usize, src_len: usize, dst_len: usize| -> (usize, usize, f32) {
        let scale = src_len as f32 / dst_len as f32;
        let s = ((dst as f32 + 0.5) * scale - 0.5).max(0.0);
        let i0 = (s as usize).min(src_len - 1);
        let i1 = (i0 + 1).min(src_len - 1);
        (i0, i1, s - i0 as f32)
    };
    let nchw = spec.layout == "nchw";
    for y in 0..h {
        let (y0, y1, fy) = axis(y, ch, h);
        let (r0, r1) = (&crop[y0 * cw..][..cw], &crop[y1 * cw..][..cw]);
        for x in 0..w {
            let (x0, x1, fx) = axis(x, cw, w);
            let top = r0[x0] as f32 + (r0[x1] as f32 - r0[x0] as f32) * fx;
            let bot = r1[x0] as f32 + (r1[x1] as f32 - r1[x0] as f32) * fx;
            let v = (top + (bot - top) * fy) / 255.0;
            for k in 0..c {
                let n = (v - spec.mean[k]) / spec.std[k];
                let idx = if nchw {
                    k * w * h + y * w + x
                } else {
                    (y * w + x) * c + k
                };
                out[idx] = n;
            }
        }
    }
    true
}

/// Softmax in place.
pub fn softmax(v: &mut [f32]) {
    let m = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0;
    for x in v.iter_mut() {
        *x = (*x - m).exp();
        sum += *x;
    }
    for x in v.iter_mut() {
        *x /= sum;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn spec(w: u32, h: u32, channels: u32, layout: &str) -> ModelSpec {
        ModelSpec {
            width: w,
            height: h,
            channels,
            layout: layout.into(),
            mean: vec![0.5; channels as usize],
            std: vec![0.25; channels as usize],
            classes: ["bird", "cloud", "aircraft", "drone"]
                .map(String::from)
                .to_vec(),
            output: "probabilities".into(),
            description: String::new(),
            crop_box: CropBox::default(),
        }
    }

    #[test]
    fn a_crop_box_is_read_from_the_contract_absent_means_the_objects_box_and_a_bad_one_is_refused()
    {
        let json = serde_json::to_string(&ModelSpec {
            crop_box: CropBox {
                scale: 1.2,
                pad_px: 22.0,
            },
            ..spec(71, 71, 1, "nchw")
        })
        .unwrap();
        let s = ModelSpec::from_json("m", &json).unwrap();
        assert_eq!((s.crop_box.scale, s.crop_box.pad_px), (1.2, 22.0));
        let mut plain: serde_json::Value = serde_json::from_str(&json).unwrap();
        plain.as_object_mut().unwrap().remove("crop_box");
        let absent = ModelSpec::from_json("m", &plain.to_string()).unwrap();
        assert_eq!(
            absent.crop_box,
            CropBox::default(),
            "absent: the object's box"
        );
        let mut bad = s.clone();
        bad.crop_box.scale = 0.0;
        assert!(bad.check("m").unwrap_err().to_string().contains("crop_box"));
    }

    #[test]
    fn the_class_order_of_the_model_maps_onto_the_contract_order() {
        let s = spec(71, 71, 3, "nchw");
        assert_eq!(s.class_map("m").unwrap(), [2, 3, 0, 1]);
        let mut twice = s.clone();
        twice.classes[1] = "bird".into();
        assert!(twice.check("m").unwrap_err().to_string().contains("twice"));
        let mut three = s.clone();
        three.classes.pop();
        assert!(three.check("m").is_err());
        let mut chans = s.clone();
        chans.channels = 4;
        assert!(chans
            .check("m")
            .unwrap_err()
            .to_string()
            .contains("channels"));
        let json = serde_json::to_string(&s).unwrap();
        assert_eq!(ModelSpec::from_json("m", &json).unwrap(), s);
        assert!(ModelSpec::from_json("m", "{\"width\": 3}").is_err());
    }

    /// Reference: the bilinear formula written out for one output pixel.
    fn reference(crop: &[u8], cw: usize, ch: usize, w: usize, h: usize, x: usize, y: usize) -> f32 {
        let sx = ((x as f64 + 0.5) * cw as f64 / w as f64 - 0.5).max(0.0);
        let sy = ((y as f64 + 0.5) * ch as f64 / h as f64 - 0.5).max(0.0);
        let (x0, y0) = (sx.floor() as usize, sy.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(cw - 1), (y0 + 1).min(ch - 1));
        let (fx, fy) = (sx - x0 as f64, sy - y0 as f64);
        let p = |xx: usize, yy: usize| crop[yy * cw + xx] as f64;
        let v = p(x0, y0) * (1.0 - fx) * (1.0 - fy)
            + p(x1, y0) * fx * (1.0 - fy)
            + p(x0, y1) * (1.0 - fx) * fy
            + p(x1, y1) * fx * fy;
        ((v / 255.0 - 0.5) / 0.25) as f32
    }

    #[test]
    fn preprocessing_matches_the_bilinear_reference_in_both_layouts() {
        let (cw, ch) = (37usize, 23usize);
        let crop: Vec<u8> = (0..cw * ch)
            .map(|i| ((i * 97 + i / cw * 13) % 256) as u8)
            .collect();
        for (w, h) in [(71usize, 71usize), (16, 9)] {
            let s = spec(w as u32, h as u32, 3, "nchw");
            let mut out = vec![0.0; s.input_len()];
            assert!(preprocess(&crop, cw as u32, ch as u32, &s, &mut out));
            let n = spec(w as u32, h as u32, 3, "nhwc");
            let mut out2 = vec![0.0; n.input_len()];
            assert!(preprocess(&crop, cw as u32, ch as u32, &n, &mut out2));
            for y in 0..h {
                for x in 0..w {
                    let r = reference(&crop, cw, ch, w, h, x, y);
                    for k in 0..3 {
                        assert!((out[k * w * h + y * w + x] - r).abs() < 1e-4);
                        assert!((out2[(y * w + x) * 3 + k] - r).abs() < 1e-4);
                    }
                }
            }
        }
        let s = spec(71, 71, 1, "nchw");
        let mut small = vec![0.0; 10];
        assert!(!preprocess(&crop, cw as u32, ch as u32, &s, &mut small));
        assert!(!preprocess(
            &crop[..5],
            cw as u32,
            ch as u32,
            &s,
            &mut vec![0.0; 71 * 71]
        ));
    }

    #[test]
    fn softmax_sums_to_one_and_keeps_the_order() {
        let mut v = [1.0, 3.0, -2.0, 9.0];
        softmax(&mut v);
        assert!((v.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(v[3] > 0.99 && v[1] > v[0] && v[0] > v[2]);
    }
}
