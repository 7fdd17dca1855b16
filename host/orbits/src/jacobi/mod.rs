//! Solvers on the Jacobi metric: motions of energy E are the geodesics of
//! g = 2(E − U(q))·M(q) (Maupertuis), so closed geodesics are periodic orbits and geodesics
//! with fixed ends are point-to-point motions.
//!
//! - [`metric`]: g, its Christoffel symbols and the Jacobi length of discrete curves.
//! - [`string`]: discrete strings (closed of a winding class, or with fixed ends) and their
//!   relaxation to geodesics.
//! - [`torus`]: toroidal orbits of a winding class α — a relaxed closed string turned into an
//!   initial state and refined by [`crate::shooting`] — and their continuation in energy.
//! - [`geodesic`]: the motion of energy E from q_A through q_B.

pub mod geodesic;
pub mod metric;
pub mod string;
pub mod torus;
