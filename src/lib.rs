//! exnb: Extended Narrow Band FLIP (Sato, Wojtan, Thuerey, Igarashi, Ando 2018) on a sparse grid.
#![warn(missing_docs)]

pub mod grid;
