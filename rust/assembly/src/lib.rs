//! facerig-assembly: the secondary parts of the template (eyeballs, lacrimal fluid, eye
//! blend, eye occlusion, lashes, teeth, gums and tongue, mouth and eye sockets) placed
//! for a subject from its skin alone, driven by its blendshapes, and checked
//! (docs/design.md#assembly; docs/assembly.md).

pub mod assemble;
pub mod blink;
pub mod checks;
pub mod iris;
pub mod lashes;
pub mod lids;
pub mod linalg;
pub mod lips;
pub mod parts;
pub mod report;
pub mod seat;
pub mod surface;

pub use assemble::{unassembled, Assembler, Assembly, DriveReport, NeutralFit, NeutralReport};
pub use blink::BlinkClosure;
pub use checks::{CheckReport, Checker, Measures};
pub use iris::Iris;
pub use lashes::{LashFollow, LashLift};
pub use lids::{LidClearances, LidCorrection};
pub use lips::{LipClearance, ToothDepths};
pub use report::{assemble_and_check, prepare, Assembled};

#[derive(Debug, thiserror::Error)]
pub enum AssemblyError {
    /// The template lacks what assembly relies on (parts, modes).
    #[error("assembly: template: {0}")]
    Template(String),
    /// The neutral or the blendshapes handed to assembly are wrong.
    #[error("assembly: {0}")]
    Input(String),
}
