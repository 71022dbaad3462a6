//! Helpers shared by native's integration tests.
#![allow(dead_code)]

pub mod tiny_run;
