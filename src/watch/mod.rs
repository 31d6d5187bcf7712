//! `swatch watch`: the station daemon. Capture folders dropped into the inbox become
//! packages (or error.json) in the outbox, each capture version exactly once, across
//! restarts and across daemons sharing an inbox. See `daemon` for the rules.

pub mod child;
pub mod claim;
pub mod config;
pub mod daemon;
pub mod job;
pub mod journal;
pub mod scan;

pub use config::{OnFinished, Overrides, StationConfig};
pub use daemon::{run, RunSummary};
pub use journal::{Entry, Journal, JournalView};
