//! jointfree-vision: under construction.
