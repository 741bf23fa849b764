//! Accuracy reports and pictures (SVG/PNG).
