//! Body model files (`--model-out`, `--model`): the acquired model with its format name, version and voxel size, checked on reading.

use super::body::BodyModel;
use serde::{Deserialize, Serialize};

/// The body-model file: an acquired model to track other takes of the
/// same subject with (`voxkin solve --model-out`, `--model`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelFile {
    /// Always `"voxkin body model"`.
    pub format: String,
    /// Format version (1).
    pub version: u32,
    /// Voxel size (mm) of the take the model was acquired from.
    pub voxel_size_mm: f64,
    /// The model (Y-up world, mm; its rest pose is the acquisition take's
    /// reference posture).
    pub model: BodyModel,
}

/// Format name in [`ModelFile::format`].
pub const MODEL_FORMAT: &str = "voxkin body model";

impl ModelFile {
    /// Wraps a model.
    pub fn new(model: BodyModel, voxel_size_mm: f64) -> ModelFile {
        ModelFile {
            format: MODEL_FORMAT.into(),
            version: 1,
            voxel_size_mm,
            model,
        }
    }

    /// Parses and validates a model file's text; the message names what
    /// is wrong.
    pub fn parse(text: &str) -> Result<ModelFile, String> {
        let mut f: ModelFile =
            serde_json::from_str(text).map_err(|e| format!("not a voxkin body model: {e}"))?;
        if f.format != MODEL_FORMAT {
            return Err(format!(
                "format is '{}', expected '{MODEL_FORMAT}'",
                f.format
            ));
        }
        if f.version != 1 {
            return Err(format!("version {} is not supported (1 is)", f.version));
        }
        if !(f.voxel_size_mm.is_finite() && f.voxel_size_mm > 0.0) {
            return Err(format!(
                "voxel_size_mm must be finite and > 0, got {}",
                crate::text::num(f.voxel_size_mm)
            ));
        }
        f.model.validate()?;
        // Older files list grown limbs last; joints in the BVH's order.
        f.model.into_depth_first();
        Ok(f)
    }
}
