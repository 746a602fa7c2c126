//! The learned methods as rows of `facerig-usd eval` (facerig_fit::table): `learned`
//! (Estimation + Tuning), `learned-estimation`, `learned-single-branch`, and the compact variant `learned-compact`. The networks see
//! the subject's neutral only.

use crate::predictor::{Predictor, Stage};
use facerig_core::Template;
use facerig_fit::table::{Method, MethodShapes, SubjectData};
use std::sync::Arc;

pub struct LearnedMethod {
    pub predictor: Arc<Predictor>,
    pub stage: Stage,
}

impl LearnedMethod {
    /// The method named `name` (`learned`, `learned-estimation`, `learned-single-branch`).
    pub fn named(predictor: Arc<Predictor>, name: &str) -> Option<LearnedMethod> {
        let stage = [
            Stage::Full,
            Stage::Estimation,
            Stage::SingleBranch,
            Stage::Compact,
        ]
        .into_iter()
        .find(|s| s.method_name() == name)?;
        Some(LearnedMethod { predictor, stage })
    }
}

impl Method for LearnedMethod {
    fn name(&self) -> &str {
        self.stage.method_name()
    }

    fn shapes(&self, template: &Template, s: &SubjectData) -> Result<MethodShapes, String> {
        let shapes = self
            .predictor
            .predict(template, &s.neutral, self.stage)
            .map_err(|e| format!("{}: {e}", s.meta.id))?;
        let v = template.vertex_count();
        Ok(MethodShapes {
            neutral: s.neutral.clone(),
            deltas: shapes.iter().map(|b| b.dense(v)).collect(),
        })
    }
}
