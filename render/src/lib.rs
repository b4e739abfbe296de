//! jointfree-render: under construction.
