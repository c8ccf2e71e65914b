//! Cross-crate end-to-end tests of osvp live in `tests/`.
