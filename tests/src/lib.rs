//! Helpers for eigenorbit's end-to-end tests: locating the built binaries, unique instance names.
