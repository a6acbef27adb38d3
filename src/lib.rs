//! msr-hil, the bench: launches the plant daemon and the controller, records every
//! service to MCAP, computes the run summary and draws the paper's figures, and hosts the
//! tools (recover, report, ...).
//!
//! # Layers
//!
//! Each layer is a top-level module folder; a module uses only its own layer and the
//! layers below it, never one above. `scripts/check-layers.sh` (run by CI) checks both
//! that and that no module dependencies form a circle, in every crate of the workspace
//! (`scripts/module_cycles.py`).
//!
//! | layer | folder | what it holds |
//! | --- | --- | --- |
//! | command line | `main.rs`, [`reference`] | the `msr-hil` subcommands (dispatch only) and the book's generated reference pages |
//! | tools | [`tools`] | commands built on the run or on recordings: `run --attach`, `run --remote-controller` and `bridge`, the fault campaign and `fault`, `latency`, `replay` (open and closed loop), `doctor`, `status`/`reset`; [`tools::run`] picks the kind of run |
//! | run machinery | [`machine`] | one `msr-hil run`: launching and supervising the processes, the recorder threads, phases, progress, the process faults it executes, the box's readiness, the run's JUnit report |
//! | live views | [`live`] | the viewers' relay, the Foxglove server, `watch`, the live-tuning client |
//! | analysis | [`analysis`] | summary, report, figures, comparisons and JUnit XML, from a recording's messages |
//! | recording | [`recording`] | the decoded run, `run.mcap` I/O and recovery, the attach gate, the window log |
//!
//! Below them all are the other crates of the workspace: `msr-shared` (wire types, the
//! stream table, configuration), `controller` and `plant-daemon` (the two processes, also
//! linked in for the multicall binary and for replay), `msr-client` (the controller-side
//! ports).
//!
//! Where a lower layer needs something only a higher one can do, it defines the type and
//! the higher one fills it in: the run takes a remote controller's link as a
//! [`machine::run::ControllerLink`], which the remote tool implements.
//!
//! The layers are folders of one crate, not crates of their own. Crates would have cargo
//! enforce the direction and could build side by side, but the layers form nearly one
//! chain (tools on the run, the run on the live views, the analysis and the recording),
//! so they would build one after the other much as the one crate does, and a change low
//! down would rebuild everything above it as it does now. They would cost the items the
//! layers share inside the crate (`pub(crate)`) becoming public API, five more manifests
//! and a new path for every user of `msr_hil::`. Folders show the same map in the tree,
//! and the check keeps it one way.

pub mod analysis;
pub mod live;
pub mod machine;
pub mod recording;
pub mod reference;
pub mod tools;
