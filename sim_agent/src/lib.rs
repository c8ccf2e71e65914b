//! The simulated osvp world. So far: procedurally generated test objects (see the binary's
//! `generate-object`); the scene, renderer, simulated arm and fleet come with the simulation
//! issues.
