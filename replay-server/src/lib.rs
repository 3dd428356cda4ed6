//! The replay service: tables of transitions with FIFO eviction, a uniform selector, a Reverb-style
//! rate limiter, and crash-safe checkpoints, served over gRPC.
