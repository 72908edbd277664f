//! The physical world the tool touches: constraint surfaces (`phi(X) = 0` and its gradient)
//! and the contact model that turns the tool's penetration into a wrench.
//!
//! May use: [`crate::util`]. Knows nothing of the arm, the sensors or the wire protocols.

pub mod contact;
pub mod surface;
