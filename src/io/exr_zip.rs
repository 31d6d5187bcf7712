//! The OpenEXR writer behind [`super::write_exr`]: float32 `B`, `G`, `R` channels in 64 x 64
//! tiles with ZIP compression, the tiles compressed in parallel by libdeflate.
//!
//! The exr crate lays out the header, the offset table and the chunks; this module only makes
//! the chunks' bytes, as OpenEXR's ZIP compressor defines them: per scan line of the tile, each
//! channel's samples in alphabetical channel order as little-endian f32; then the even bytes
//! followed by the odd ones, each byte replaced by its difference from the one before plus 128
//! (mod 256); then one zlib stream. A tile that would not shrink, or whose first lines shrink
//! by less than 20 % ([`STORE_RAW_ABOVE`]), is stored raw, as OpenEXR allows in a ZIP file (a
//! reader tells the two apart by the chunk's size). The exr crate compresses with
//! miniz_oxide at level 4, where 78 % of a 24-megapixel `swatch merge` went; libdeflate at
//! [`DEFLATE_LEVEL`] compresses the same tiles about 5x faster.

use std::io::{Seek, Write};

use exr::block::chunk::{Chunk, CompressedBlock, CompressedTileBlock, TileCoordinates};
use exr::block::writer::ChunksWriter as _;
use exr::compression::Compression;
use exr::math::Vec2;
use exr::meta::attribute::{ChannelDescription, IntegerBounds, LevelMode, LineOrder, SampleType, Text, TileDescription};
use exr::meta::header::{Header, LayerAttributes};
use exr::math::RoundingMode;
use exr::meta::BlockDescription;
use exr::prelude::SmallVec;
use rayon::prelude::*;

/// Tile side, pixels: 64 x 64 tiles compressed a merged photo 15 % smaller than 16-line strips
/// (205 MB against 241 MB for a noisy 24-megapixel merge, libdeflate level 1).
pub const TILE: usize = 64;

/// libdeflate compression level (1 fastest .. 12 smallest). Measured on a 24-megapixel merge
/// (one thread): level 1 2.1 s and 205 MB, level 3 3.9 s and 197 MB, level 6 3.8 s and 195 MB.
pub const DEFLATE_LEVEL: i32 = 1;

/// Tiles compressed at once per worker thread before they are written in order (bounds the
/// memory held by compressed tiles not yet written).
const TILES_IN_FLIGHT_PER_THREAD: usize = 8;

/// Writes `pixels` (`width x height`, row-major, row 0 at the top, linear R, G, B) to `out` as
/// described in the module documentation.
pub(super) fn write_rgb_f32<W: Write + Seek>(out: W, width: usize, height: usize, pixels: &[[f32; 3]]) -> exr::error::UnitResult {
    if pixels.len() != width * height {
        return Err(exr::error::Error::Invalid(std::borrow::Cow::Owned(format!("{} pixels for a {width}x{height} image", pixels.len()))));
    }
    let channels: SmallVec<[ChannelDescription; 5]> =
        ["B", "G", "R"].into_iter().map(|name| ChannelDescription::named(name, SampleType::F32)).collect();
    let blocks = BlockDescription::Tiles(TileDescription {
        tile_size: Vec2(TILE, TILE),
        level_mode: LevelMode::Singular,
        rounding_mode: RoundingMode::Down,
    });
    let attributes = LayerAttributes { software_name: Some(Text::from("swatch")), ..LayerAttributes::default() };
    let header = Header::new(Text::from(""), (width, height), channels)
        .with_encoding(Compression::ZIP16, blocks, LineOrder::Increasing)
        .with_attributes(attributes);
    let headers: exr::meta::Headers = SmallVec::from_vec(vec![header]);
    exr::block::write(out, headers, true, |meta, writer| {
        let header = &meta.headers[0];
        let tiles: Vec<(usize, TileCoordinates, IntegerBounds)> = header
            .enumerate_ordered_blocks()
            .map(|(index, tile)| Ok((index, tile.location, header.get_absolute_block_pixel_coordinates(tile.location)?)))
            .collect::<exr::error::Result<_>>()?;
        let batch = TILES_IN_FLIGHT_PER_THREAD * rayon::current_num_threads().max(1);
        for tiles in tiles.chunks(batch) {
            let compressed: Vec<Vec<u8>> = tiles
                .par_iter()
                .map_init(
                    || libdeflater::Compressor::new(libdeflater::CompressionLvl::new(DEFLATE_LEVEL).unwrap_or_default()),
                    |compressor, (_, _, bounds)| {
                        let origin = (bounds.position.x() as usize, bounds.position.y() as usize);
                        compress_tile(compressor, pixels, width, origin, (bounds.size.width(), bounds.size.height()))
                    },
                )
                .collect();
            for (&(index, coordinates, _), bytes) in tiles.iter().zip(compressed) {
                let block = CompressedTileBlock { coordinates, compressed_pixels_le: bytes };
                writer.write_chunk(index, Chunk { layer_index: 0, compressed_block: CompressedBlock::Tile(block) })?;
            }
        }
        Ok(())
    })
}

/// A tile whose first [`PROBE_LINES`] scan lines deflate to more than this fraction of their
/// size is stored raw without deflating the rest: on a noisy merged photo most tiles shrink by
/// only 5-15 % (the low mantissa bytes are noise), and deflate costs about 7 ns a byte.
pub const STORE_RAW_ABOVE: f64 = 0.8;

/// Scan lines of a tile deflated to decide whether the whole tile is worth deflating.
const PROBE_LINES: usize = 8;

/// The chunk bytes of the tile at pixel `origin` of `size` (see the module docs): deflated,
/// or raw when deflate would not shrink it, or would shrink its first lines by less than
/// `1 - STORE_RAW_ABOVE`.
fn compress_tile(
    compressor: &mut libdeflater::Compressor,
    pixels: &[[f32; 3]],
    width: usize,
    origin: (usize, usize),
    size: (usize, usize),
) -> Vec<u8> {
    if size.1 > 2 * PROBE_LINES {
        let probe = predicted_tile_bytes(pixels, width, origin, (size.0, PROBE_LINES));
        let mut out = vec![0u8; compressor.zlib_compress_bound(probe.len())];
        match compressor.zlib_compress(&probe, &mut out) {
            Ok(len) if (len as f64) <= STORE_RAW_ABOVE * probe.len() as f64 => {}
            _ => return tile_bytes(pixels, width, origin, size),
        }
    }
    let predicted = predicted_tile_bytes(pixels, width, origin, size);
    let mut out = vec![0u8; compressor.zlib_compress_bound(predicted.len())];
    match compressor.zlib_compress(&predicted, &mut out) {
        Ok(len) if len < predicted.len() => {
            out.truncate(len);
            out
        }
        // Incompressible (or the bound was too small, which libdeflate rules out): stored raw.
        _ => tile_bytes(pixels, width, origin, size),
    }
}

/// The tile's samples as OpenEXR lays them out uncompressed: per scan line, the `B`, `G`, `R`
/// samples of that line as little-endian f32.
pub(crate) fn tile_bytes(pixels: &[[f32; 3]], width: usize, (x0, y0): (usize, usize), (w, h): (usize, usize)) -> Vec<u8> {
    let mut raw = Vec::with_capacity(w * h * 12);
    for y in y0..y0 + h {
        let row = &pixels[y * width + x0..y * width + x0 + w];
        for channel in [2, 1, 0] {
            raw.extend(row.iter().flat_map(|p| p[channel].to_le_bytes()));
        }
    }
    raw
}

/// [`tile_bytes`] through OpenEXR's ZIP predictor (even-indexed bytes, then odd-indexed ones,
/// each replaced by `(byte - previous byte + 128) mod 256`, the first kept), built in one pass:
/// sample `i`'s little-endian bytes `b0 b1 b2 b3` are raw bytes `4i .. 4i + 3`, so `b0 b2` go to
/// the first half at `2i`, `b1 b3` to the second half at `2i`.
pub(crate) fn predicted_tile_bytes(pixels: &[[f32; 3]], width: usize, (x0, y0): (usize, usize), (w, h): (usize, usize)) -> Vec<u8> {
    let n = w * h * 12;
    let mut out = vec![0u8; n];
    let (first, second) = out.split_at_mut(n / 2);
    let mut pairs = first.chunks_exact_mut(2).zip(second.chunks_exact_mut(2));
    for y in y0..y0 + h {
        let row = &pixels[y * width + x0..y * width + x0 + w];
        for channel in [2, 1, 0] {
            for (p, (even, odd)) in row.iter().zip(pairs.by_ref()) {
                let b = p[channel].to_le_bytes();
                even.copy_from_slice(&[b[0], b[2]]);
                odd.copy_from_slice(&[b[1], b[3]]);
            }
        }
    }
    for i in (1..n).rev() {
        out[i] = out[i].wrapping_sub(out[i - 1]).wrapping_add(128);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// OpenEXR's predictor written the slow, literal way.
    fn predictor_by_definition(raw: &[u8]) -> Vec<u8> {
        let mut split: Vec<u8> = raw.iter().step_by(2).copied().collect();
        split.extend(raw.iter().skip(1).step_by(2));
        let mut out = split.clone();
        for i in 1..split.len() {
            out[i] = ((i32::from(split[i]) - i32::from(split[i - 1]) + 128 + 256) % 256) as u8;
        }
        out
    }

    #[test]
    fn one_pass_predictor_matches_the_definition() {
        let (width, height) = (70, 5);
        let pixels: Vec<[f32; 3]> =
            (0..width * height).map(|i| [i as f32 * 0.37, -(i as f32).sqrt(), 1e30 / (1.0 + i as f32)]).collect();
        for (origin, size) in [((0, 0), (64, 5)), ((64, 1), (6, 4)), ((3, 2), (1, 1))] {
            let raw = tile_bytes(&pixels, width, origin, size);
            assert_eq!(raw.len(), size.0 * size.1 * 12);
            assert_eq!(predicted_tile_bytes(&pixels, width, origin, size), predictor_by_definition(&raw), "tile at {origin:?}");
        }
    }

    #[test]
    fn incompressible_tile_is_stored_raw_and_a_smooth_one_compressed() {
        let width = 64;
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let noise: Vec<[f32; 3]> = (0..width * 64)
            .map(|_| {
                let mut s = || {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    f32::from_bits((state as u32 & 0x807f_ffff) | ((100 + (state >> 40) as u32 % 50) << 23))
                };
                [s(), s(), s()]
            })
            .collect();
        let smooth: Vec<[f32; 3]> = (0..width * 64).map(|i| [i as f32, 1.0, 0.5]).collect();
        let mut compressor = libdeflater::Compressor::new(libdeflater::CompressionLvl::new(DEFLATE_LEVEL).expect("level"));
        let stored = compress_tile(&mut compressor, &noise, width, (0, 0), (64, 64));
        assert_eq!(stored, tile_bytes(&noise, width, (0, 0), (64, 64)));
        let packed = compress_tile(&mut compressor, &smooth, width, (0, 0), (64, 64));
        assert!(packed.len() < 64 * 64 * 12 / 4, "smooth tile compressed to {} bytes", packed.len());
    }
}
