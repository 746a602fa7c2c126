//! Progress reporting from long stages without tying the core to a terminal: the CLI
//! plugs in progress bars, tests and library users get silence.

pub trait Progress: Sync {
    /// A new phase of `total` steps begins.
    fn start(&self, _what: &str, _total: u64) {}
    /// `n` more steps are done.
    fn advance(&self, _n: u64) {}
    /// The phase is over.
    fn finish(&self) {}
}

/// Reports nothing.
pub struct Silent;

impl Progress for Silent {}
