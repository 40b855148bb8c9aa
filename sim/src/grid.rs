//! A dense 2-D grid in the world's x-y plane (REP 103: x forward/east, y left/north).
//! Cell (i, j) covers `[origin.x + i*res, origin.x + (i+1)*res) x [origin.y + j*res, ...)`,
//! the map_server convention (origin = lower-left corner of cell (0, 0)).

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Grid<T> {
    pub width: usize,
    pub height: usize,
    pub resolution_m: f64,
    /// World coordinates of the lower-left corner of cell (0, 0).
    pub origin_m: [f64; 2],
    pub data: Vec<T>,
}

impl<T: Clone> Grid<T> {
    pub fn new(width: usize, height: usize, resolution_m: f64, origin_m: [f64; 2], fill: T) -> Self {
        Self { width, height, resolution_m, origin_m, data: vec![fill; width * height] }
    }

    /// A grid of the same geometry with another cell type.
    pub fn like<U: Clone>(&self, fill: U) -> Grid<U> {
        Grid::new(self.width, self.height, self.resolution_m, self.origin_m, fill)
    }
}

impl<T> Grid<T> {
    #[inline]
    pub fn idx(&self, i: usize, j: usize) -> usize {
        j * self.width + i
    }

    #[inline]
    pub fn in_bounds(&self, i: i64, j: i64) -> bool {
        i >= 0 && j >= 0 && (i as usize) < self.width && (j as usize) < self.height
    }

    #[inline]
    pub fn get(&self, i: i64, j: i64) -> Option<&T> {
        if self.in_bounds(i, j) {
            Some(&self.data[j as usize * self.width + i as usize])
        } else {
            None
        }
    }

    #[inline]
    pub fn at(&self, i: usize, j: usize) -> &T {
        &self.data[j * self.width + i]
    }

    #[inline]
    pub fn at_mut(&mut self, i: usize, j: usize) -> &mut T {
        let w = self.width;
        &mut self.data[j * w + i]
    }

    /// The cell containing a world point (may be out of bounds).
    #[inline]
    pub fn cell_of(&self, x: f64, y: f64) -> (i64, i64) {
        (((x - self.origin_m[0]) / self.resolution_m).floor() as i64, ((y - self.origin_m[1]) / self.resolution_m).floor() as i64)
    }

    /// World coordinates of a cell centre.
    #[inline]
    pub fn center_of(&self, i: i64, j: i64) -> (f64, f64) {
        (self.origin_m[0] + (i as f64 + 0.5) * self.resolution_m, self.origin_m[1] + (j as f64 + 0.5) * self.resolution_m)
    }

    pub fn extent_m(&self) -> [f64; 2] {
        [self.width as f64 * self.resolution_m, self.height as f64 * self.resolution_m]
    }
}
