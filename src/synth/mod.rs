//! Synthetic BOP datasets: procedural objects, scene layouts and a BOP writer.

pub mod gtinfo;
pub mod objects;
pub mod shapes;
