//! # resdock-task — the docking task (work in progress; modules are enabled as the physics layer lands)
#![warn(missing_docs)]
