//! `facerig-usd`: face rigs from a single neutral scan, written as OpenUSD.

// The commands are the library target (src/lib.rs), shared with the Python bindings.
use facerig_cli::commands;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "facerig-usd",
    version,
    about = "Generate animation-ready face rigs from a single neutral scan, written as OpenUSD",
    long_about = "Generate animation-ready face rigs from a single neutral scan, written as OpenUSD.\n\n\
        The template is ICT-FaceKit's FaceXModel: pass --template (a FaceXModel folder or \
        FaceXModel.tar.xz), or set FACERIG_TEMPLATE; otherwise shared/ict-facekit/FaceXModel.tar.xz \
        beside the repository is used. A binary cache under the user's cache dir \
        (FACERIG_CACHE_DIR overrides it) makes later loads fast."
)]
struct Cli {
    #[command(flatten)]
    template: commands::TemplateArgs,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Inspect the template: counts, parts, blendshapes, identity modes, cleaning.
    #[command(subcommand)]
    Template(commands::template::TemplateCommand),
    /// Sample an identity from the template's PCA and write its neutral mesh.
    Sample(commands::sample::SampleArgs),
    /// Inspect mesh files.
    #[command(subcommand)]
    Mesh(commands::mesh::MeshCommand),
    /// Generate the synthetic capture database (subjects, FACS and performance scans, truth).
    Synth(commands::synth::SynthArgs),
    /// Check or measure a capture database.
    #[command(subcommand)]
    Dataset(commands::dataset::DatasetCommand),
    /// Reconstruction benchmark (the paper's Table 2) of blendshape methods on a database.
    Eval(commands::eval::EvalArgs),
    /// Register a raw scan (any topology, units, orientation) into the template's topology, with its albedo.
    Register(commands::register::RegisterArgs),
    /// Generate a face rig (USD) from a neutral scan, or from a sampled identity.
    Generate(commands::generate::GenerateArgs),
    /// Generate many rigs from a manifest (JSON Lines), one folder each, with a summary;
    /// --shard K/N for render-farm tasks, --merge to join their summaries (docs/batch.md).
    Batch(commands::batch::BatchArgs),
    /// Fit a rig to a subject's own expression scans (example-based facial rigging).
    Fit(commands::fit::FitArgs),
    /// Dynamic textures: bake compress/stretch sets, blend a rig's maps, measure them.
    #[command(subcommand)]
    Textures(commands::textures::TexturesCommand),
    /// Texture networks: their training pack and their evaluation (docs/texture-nets.md).
    #[command(subcommand)]
    TextureNets(commands::texture_nets::TextureNetsCommand),
    /// Rig tools for checking a generated rig (evaluate weights in Rust).
    #[command(subcommand)]
    Rig(commands::rig::RigCommand),
    /// Export a capture database as the training pack of the blendshape networks (tensors
    /// the PyTorch training package reads; subjects/ only, never truth/).
    TrainData(commands::train::TrainDataArgs),
    /// Train networks: runs `python -m facerig_train WHAT ARGS…` (scripts/facerig_train,
    /// in .venv-train; see scripts/train-env.sh).
    Train(commands::train::TrainArgs),
}

fn main() -> ExitCode {
    // Die quietly when stdout is closed early (`facerig-usd template info | head`), as
    // Unix tools do, instead of panicking on the failed write.
    #[cfg(unix)]
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    // Ctrl-C / kill: remove the temporary output folders before dying of the signal.
    if let Err(e) = facerig_core::fsutil::install_signal_cleanup() {
        eprintln!("warning: no cleanup on signals: {e}");
    }
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Template(c) => commands::template::run(c, &cli.template),
        Command::Sample(a) => commands::sample::run(a, &cli.template),
        Command::Mesh(c) => commands::mesh::run(c, &cli.template),
        Command::Synth(a) => commands::synth::run(a, &cli.template),
        Command::Dataset(c) => commands::dataset::run(c, &cli.template),
        Command::Eval(a) => commands::eval::run(a, &cli.template),
        Command::Register(a) => commands::register::run(a, &cli.template),
        Command::Generate(a) => commands::generate::run(a, &cli.template),
        Command::Batch(a) => commands::batch::run(a, &cli.template),
        Command::Fit(a) => commands::fit::run(a, &cli.template),
        Command::Rig(c) => commands::rig::run(c, &cli.template),
        Command::Textures(c) => commands::textures::run(c, &cli.template),
        Command::TextureNets(c) => commands::texture_nets::run(c, &cli.template),
        Command::TrainData(a) => commands::train::run_data(a, &cli.template),
        Command::Train(a) => commands::train::run_train(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

