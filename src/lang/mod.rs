//! The model language: constraint families declared in `models/*.lsq` files.
