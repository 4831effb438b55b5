//! # shsph: Modified Smoothed Particle Hydrodynamics for centrifugal SHS
//!
//! The numerical core, in plain Rust (no Python): kernels, neighbour search,
//! MSPH moment matrices compiled into sparse stencils, and operators built on
//! them. The PyO3 bindings live in [`python`] behind the `python` feature.
//!
//! Data flow: a validated [`cloud::Cloud`] -> [`neighbours::NeighbourList`] ->
//! per-particle [`moments`] systems -> [`operators::Stencils`] -> sparse
//! mat-vecs ([`sparse`]).

// `!(x > 0.0)` is how this crate rejects NaN along with the out-of-range
// values (a NaN compares false): written so on purpose, not `x <= 0.0`.
#![allow(clippy::neg_cmp_op_on_partial_ord)]
// The moment systems and stencils index small fixed-size arrays by the
// indices of the formulas (phi[1 + a], jac[p][q]); those loops stay as written.
#![allow(clippy::needless_range_loop)]

pub mod banded;
pub mod cloud;
pub mod conduction;
pub mod dissection;
pub mod error;
pub mod heat;
pub mod kernel;
pub mod lane;
pub mod moments;
pub mod neighbours;
pub mod nnls;
pub mod operators;
pub mod pages;
pub mod positive;
pub mod quartic;
pub mod rheology;
pub mod scratch;
pub mod settling;
pub mod simulation;
pub mod sparse;
pub mod spectrum;
pub mod temperature;
#[cfg(test)]
mod testing;

#[cfg(feature = "python")]
pub mod python;

pub use error::{CoreError, Result};
pub use kernel::{Kernel, KernelKind};
pub use neighbours::NeighbourList;
pub use operators::{Geometry, IllConditionedPolicy, StencilOptions, Stencils};
