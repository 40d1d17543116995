#![warn(missing_docs)]
//! # skywatch-matching
//!
//! Cross-camera association of local tracks without camera poses (seed 000,
//! Alg. 1), online:
//! - [`TrackStore`] keeps a bounded history per local track (time-stamped centres,
//!   sizes, mean appearance, fused class) and ages tracks out.
//! - [`associate`] matches the live tracks of each camera pair (the reference
//!   camera against every other, or every pair with `all_pairs`) over a trailing
//!   window: a cost matrix between tracks that overlap in time, dustbin rows and
//!   columns for objects seen by one camera only, and the Jonker–Volgenant
//!   solver. Affinity Ψ = w_app·Ψ_app + (1 − w_app)·Ψ_geo with
//!   w_app = min(box size / λ_box, 1); Ψ_app is the distance of mean appearance
//!   vectors, Ψ_geo the error of the co-occurring centres under a homography
//!   (transfer error) or a fundamental matrix (Sampson error). Co-occurring means
//!   captured within `sync_tolerance_ms` of each other, after the pair's learned
//!   time offset.
//! - Static cameras keep their geometry ([`PairGeometry`]): a fundamental matrix
//!   and time offset per camera pair, learned from the tracks themselves
//!   ([`learn_geometry`], judged with [`explain`]), the offset chosen by a vote
//!   over learnings or, when it drifts, following the drift ([`PairClock`]), the
//!   model refitted from the accepted matches of the run.
//! - [`IdBook`] turns the matches of every round into evidence per track pair,
//!   joins tracks into objects by their strongest links and hands global ids on
//!   one to one (ids follow objects across fragments; wrong early links are
//!   undone); it can be saved and taken over by a restarted matcher.
//!
//! One module per concept: [`params`](MatcherParams), [`store`](TrackStore),
//! affinities (co-occurrence, Ψ), [`geometry`] (learning, clocks, reservoirs),
//! [`associate`], ids ([`IdBook`]) and the synchronous replay ([`SyncMatcher`]).
mod affinity;
mod associate;
pub mod geometry;
mod ids;
mod params;
mod store;
mod sync;
#[cfg(test)]
mod testutil;

pub use affinity::{co_occurring, co_occurring_shifted, Correspondences};
pub use associate::{associate, PairMatch};
pub use geometry::learn::{explain, learn_geometry, Explained};
pub use geometry::{thin_reservoir, PairClock, PairGeometry, PairKey};
pub use ids::{IdBook, Reid, SavedId};
pub use params::{MatcherParams, Mode};
pub use store::{Obs, TrackHistory, TrackKey, TrackStore};
pub use sync::SyncMatcher;
