//! The wire format. Only this crate knows it: services convert to and from domain types at the edge.
