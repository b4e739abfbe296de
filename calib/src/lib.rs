//! jointfree-calib: under construction.
