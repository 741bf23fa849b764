//! Accuracy reports and pictures (SVG/PNG).

mod accuracy;
mod picture;

pub use accuracy::{
    Accuracy, Error, ErrorStats, PAPER_IRREGULAR, PAPER_REGULAR, PaperFigures, TreeError, accuracy,
};
pub use picture::{Scene, histogram_scene, map_scene};
