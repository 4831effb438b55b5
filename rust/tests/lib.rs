//! Integration tests of the numerical core (one binary, one module per concept).

mod common;
mod convergence;
mod fused;
mod heat;
mod kernel;
mod neighbours;
mod policy;
mod properties;
mod quartic;
mod reproduction;
mod stability;
