pub mod batch;
pub mod dataset;
pub mod eval;
pub mod fit;
pub mod generate;
pub mod mesh;
pub mod register;
pub mod rig;
pub mod sample;
pub mod synth;
pub mod template;
pub mod texture_nets;
pub mod texture_nets_bound;
pub mod textures;
pub mod textures_eval;
pub mod train;

use anyhow::Result;
use clap::Args;
use facerig_core::template::{CachePolicy, LoadOptions, Template};
use std::path::PathBuf;

/// Template options shared by every subcommand.
#[derive(Args, Clone, Debug)]
pub struct TemplateArgs {
    /// ICT-FaceKit FaceXModel folder or FaceXModel.tar.xz [default: $FACERIG_TEMPLATE, then
    /// shared/ict-facekit/FaceXModel.tar.xz beside the repository]
    #[arg(long, global = true, value_name = "PATH")]
    pub template: Option<PathBuf>,
    /// Do not read or write the binary template cache.
    #[arg(long, global = true)]
    pub no_cache: bool,
    /// Rebuild the binary template cache from the source.
    #[arg(long, global = true, conflicts_with = "no_cache")]
    pub refresh_cache: bool,
}

impl TemplateArgs {
    pub fn load(&self) -> Result<Template> {
        let options = LoadOptions {
            template: self.template.clone(),
            cache: if self.no_cache {
                CachePolicy::Off
            } else if self.refresh_cache {
                CachePolicy::Refresh
            } else {
                CachePolicy::Use
            },
            cache_dir: None,
        };
        Ok(Template::load(&options, &crate::progress::Bar::default())?)
    }
}
