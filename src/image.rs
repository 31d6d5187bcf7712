//! Flat, row-major image buffers shared by every stage. Knows nothing of files or OpenCV.

/// Linear RGB radiance image, interleaved `[r, g, b]` per pixel, rows top to bottom.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width * height` pixels, row-major, row 0 at the top.
    pub pixels: Vec<[f32; 3]>,
}

impl RgbImage {
    /// A black image of the given size.
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height, pixels: vec![[0.0; 3]; width * height] }
    }

    /// Wraps a pixel vector; `pixels.len()` must be `width * height`.
    pub fn from_pixels(width: usize, height: usize, pixels: Vec<[f32; 3]>) -> Self {
        assert_eq!(pixels.len(), width * height, "pixel count must match the image size");
        Self { width, height, pixels }
    }

    /// The pixel at column `x`, row `y`.
    #[inline]
    pub fn get(&self, x: usize, y: usize) -> [f32; 3] {
        self.pixels[y * self.width + x]
    }

    /// Mutable access to the pixel at column `x`, row `y`.
    #[inline]
    pub fn get_mut(&mut self, x: usize, y: usize) -> &mut [f32; 3] {
        &mut self.pixels[y * self.width + x]
    }

    /// Copies the rectangle `[x, x+w) x [y, y+h)`; the caller keeps it inside the image.
    pub fn crop(&self, x: usize, y: usize, w: usize, h: usize) -> Self {
        let mut out = Self::new(w, h);
        for row in 0..h {
            let src = (y + row) * self.width + x;
            out.pixels[row * w..(row + 1) * w].copy_from_slice(&self.pixels[src..src + w]);
        }
        out
    }
}

/// Binary region of interest, one `bool` per pixel, same layout as [`RgbImage`].
#[derive(Clone, Debug, PartialEq)]
pub struct Mask {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `true` where the pixel belongs to the exemplar.
    pub inside: Vec<bool>,
}

impl Mask {
    /// A mask with every pixel set to `value`.
    pub fn filled(width: usize, height: usize, value: bool) -> Self {
        Self { width, height, inside: vec![value; width * height] }
    }

    /// Rasterises a polygon given in pixel coordinates (x right, y down, pixel centres at
    /// +0.5): a pixel is inside when its centre is, by the even-odd rule.
    pub fn from_polygon(width: usize, height: usize, polygon: &[[f64; 2]]) -> Self {
        let mut m = Self::filled(width, height, false);
        if polygon.len() < 3 {
            return m;
        }
        for y in 0..height {
            let py = y as f64 + 0.5;
            // Crossings of this row's centre line with the polygon's edges.
            let mut xs: Vec<f64> = polygon
                .iter()
                .zip(polygon.iter().cycle().skip(1))
                .filter(|(a, b)| (a[1] <= py) != (b[1] <= py))
                .map(|(a, b)| a[0] + (py - a[1]) / (b[1] - a[1]) * (b[0] - a[0]))
                .collect();
            xs.sort_by(|a, b| a.total_cmp(b));
            for pair in xs.chunks_exact(2) {
                let x0 = (pair[0] - 0.5).ceil().max(0.0) as usize;
                let x1 = ((pair[1] - 0.5).ceil().max(0.0) as usize).min(width);
                for x in x0..x1 {
                    m.inside[y * width + x] = true;
                }
            }
        }
        m
    }

    /// Copies the rectangle `[x, x+w) x [y, y+h)`; the caller keeps it inside the mask.
    pub fn crop(&self, x: usize, y: usize, w: usize, h: usize) -> Self {
        let mut out = Self::filled(w, h, false);
        for row in 0..h {
            let src = (y + row) * self.width + x;
            out.inside[row * w..(row + 1) * w].copy_from_slice(&self.inside[src..src + w]);
        }
        out
    }

    /// The mask shrunk by the whole factor `k` (`width / k` x `height / k`, partial blocks at
    /// the edges dropped): a pixel is inside only when its whole k x k block is.
    pub fn shrink_all(&self, k: usize) -> Self {
        let k = k.max(1);
        let (w, h) = (self.width / k, self.height / k);
        let mut out = Self::filled(w, h, false);
        for y in 0..h {
            for x in 0..w {
                out.inside[y * w + x] = (0..k).all(|dy| (0..k).all(|dx| self.inside[(y * k + dy) * self.width + x * k + dx]));
            }
        }
        out
    }

    /// Number of pixels inside the mask.
    pub fn count(&self) -> usize {
        self.inside.iter().filter(|&&b| b).count()
    }

    /// Bounding box `(x, y, w, h)` of the inside pixels, `None` when empty.
    pub fn bounding_box(&self) -> Option<(usize, usize, usize, usize)> {
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for y in 0..self.height {
            for x in 0..self.width {
                if self.inside[y * self.width + x] {
                    x0 = x0.min(x);
                    y0 = y0.min(y);
                    x1 = x1.max(x);
                    y1 = y1.max(y);
                }
            }
        }
        (x0 != usize::MAX).then(|| (x0, y0, x1 - x0 + 1, y1 - y0 + 1))
    }
}

/// Luminance of linear Rec.709 RGB (the weights used for every "intensity" in swatch unless a
/// parameter says otherwise).
#[inline]
pub fn luminance(c: [f32; 3]) -> f32 {
    0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]
}

/// The upper median of `values` (the element at index `len / 2` once sorted; NaN sorts last),
/// reordering them; `None` when empty.
pub fn median_in_place(values: &mut [f32]) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let mid = values.len() / 2;
    Some(*values.select_nth_unstable_by(mid, |a, b| a.total_cmp(b)).1)
}

/// `img` resampled (bilinear, Triangle filter: no overshoot) to at least `min_width` pixels
/// wide, aspect kept; returned as is when already that wide. Non-finite pixels become 0.
pub fn widened_to(img: RgbImage, min_width: usize) -> RgbImage {
    if img.width >= min_width || img.width == 0 || img.height == 0 {
        return img;
    }
    let height = (img.height * min_width).div_ceil(img.width);
    // `image` clamps float pixels to [0, 1] when resizing: resample radiance divided by its maximum.
    let finite = |c: f32| if c.is_finite() { c.max(0.0) } else { 0.0 };
    let max = img.pixels.iter().flatten().map(|&c| finite(c)).fold(0.0f32, f32::max);
    let k = if max > 0.0 { 1.0 / max } else { 1.0 };
    let buf = ::image::Rgb32FImage::from_fn(img.width as u32, img.height as u32, |x, y| {
        ::image::Rgb(img.get(x as usize, y as usize).map(|c| finite(c) * k))
    });
    let out = ::image::imageops::resize(&buf, min_width as u32, height as u32, ::image::imageops::FilterType::Triangle);
    RgbImage::from_pixels(min_width, height, out.pixels().map(|p| p.0.map(|c| c / k)).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_is_the_middle_of_the_sorted_values() {
        let values: Vec<f32> = (0..101).map(|i| ((i * 37) % 101) as f32 * 0.5).collect();
        for n in [1usize, 2, 7, 100, 101] {
            let mut sorted = values[..n].to_vec();
            sorted.sort_by(f32::total_cmp);
            assert_eq!(median_in_place(&mut values[..n].to_vec()), Some(sorted[n / 2]));
        }
        assert_eq!(median_in_place(&mut []), None);
    }

    #[test]
    fn mask_crop_and_shrink_match_a_per_pixel_reference() {
        let (w, h) = (11usize, 7usize);
        let m = Mask { width: w, height: h, inside: (0..w * h).map(|i| (i * 7 + i / w) % 5 != 0).collect() };
        let c = m.crop(2, 1, 6, 4);
        for y in 0..4 {
            for x in 0..6 {
                assert_eq!(c.inside[y * 6 + x], m.inside[(y + 1) * w + x + 2]);
            }
        }
        for k in [1usize, 2, 3] {
            let s = m.shrink_all(k);
            assert_eq!((s.width, s.height), (w / k, h / k));
            for y in 0..s.height {
                for x in 0..s.width {
                    let mut all = true;
                    for dy in 0..k {
                        for dx in 0..k {
                            all &= m.inside[(y * k + dy) * w + x * k + dx];
                        }
                    }
                    assert_eq!(s.inside[y * s.width + x], all, "k {k} at ({x}, {y})");
                }
            }
        }
    }

    #[test]
    fn widening_keeps_radiance_above_one() {
        // A horizontal ramp of radiance 100..700: resampled linearly it stays a ramp (the
        // closed-form reference), far above the [0, 1] `image` clamps floats to.
        let (w, h) = (64usize, 10usize);
        let ramp = |x: f32| 100.0 + 600.0 * x / (w - 1) as f32;
        let img = RgbImage::from_pixels(w, h, (0..w * h).map(|i| [ramp((i % w) as f32); 3]).collect());
        let out = widened_to(img.clone(), 256);
        assert_eq!((out.width, out.height), (256, 40));
        for x in 8..248 {
            // Output pixel centre x + 0.5 maps to input coordinate (x + 0.5) / 4 - 0.5.
            let want = ramp((x as f32 + 0.5) / 4.0 - 0.5);
            let got = out.get(x, 20)[0];
            assert!((got - want).abs() < 0.01 * want, "x {x}: {got} for {want}");
        }
        assert_eq!(widened_to(img.clone(), 64), img, "already wide enough: unchanged");
        let mut nan = img;
        nan.pixels[5] = [f32::NAN, f32::INFINITY, -1.0];
        assert!(widened_to(nan, 200).pixels.iter().flatten().all(|c| c.is_finite() && *c >= 0.0));
    }
}
