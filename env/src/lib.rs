//! The point-robot world: a 32×32 occupancy grid, a disk robot of radius 1, sparse rewards,
//! workspace generators per level, and hindsight relabeling.
//!
//! Pure and deterministic given a seed: no tokio, no tonic, no I/O.
