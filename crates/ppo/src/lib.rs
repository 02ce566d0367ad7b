//! resdock-ppo: this layer is being written; see docs/ARCHITECTURE.md.
#![warn(missing_docs)]
