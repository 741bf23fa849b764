//! Subcommands of the `olivar` binary, one file each.

pub mod adjust;
pub mod bag;
pub mod bench;
pub mod check;
pub mod corridor;
pub mod example;
pub mod kkt;
pub mod map;
pub mod simulate;
pub mod solve;
