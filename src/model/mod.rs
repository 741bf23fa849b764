//! Instantiation of checked models onto the engine (inline or lifted formulation).
