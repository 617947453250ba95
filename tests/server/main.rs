//! The HTTP service end to end: real servers on port 0, a real HTTP client, real files in a
//! temporary models directory. Every response is checked against `openapi.yaml`
//! ([`support::Spec::check`]).

mod auth;
mod bodies;
mod boundary;
mod cancel;
mod contract;
mod crash;
mod errors;
mod flood;
mod memory;
mod process;
mod readme;
mod registry;
mod stream;
mod support;
mod view;
mod walkthrough;
mod watch;
