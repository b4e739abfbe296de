//! jointfree-control: under construction.
