//! The tests that cross the workspace's crates (see the crate's documentation), in one test
//! binary: each binary links burn, MuJoCo and the web package, so one keeps the build short,
//! and the tests share one tiny exported run ([`macaw_tests::tiny_export`]).

mod conformance_files;
mod export_to_web;
mod families;
mod readme_commands;
mod readme_main_job;
