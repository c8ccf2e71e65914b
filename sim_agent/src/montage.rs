//! Contact sheets: images (files, or a dataset folder's training frames in order) scaled to one
//! tile width and laid out in a grid, as one PNG — the README's pictures
//! (`scripts/figures.sh`), or a quick look at what a robot captured.

use std::path::{Path, PathBuf};

use image::{imageops, RgbImage};

/// Why a contact sheet could not be made.
#[derive(Debug, thiserror::Error)]
pub enum MontageError {
    /// Nothing to lay out.
    #[error("no images given")]
    Empty,
    /// A tile width or column count of zero.
    #[error("the tile width and the number of columns must be at least 1")]
    BadLayout,
    /// An input could not be read.
    #[error("{path}: {reason}")]
    Read {
        /// The file or folder.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The sheet could not be written.
    #[error("{path}: {reason}")]
    Write {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: image::ImageError,
    },
}

/// The images `inputs` name: a file is itself, a folder with a `transforms.json` gives its
/// training frames (at most `per_dataset`, evenly picked along the capture order).
pub fn collect_images(
    inputs: &[PathBuf],
    per_dataset: usize,
) -> Result<Vec<PathBuf>, MontageError> {
    let mut images = Vec::new();
    for input in inputs {
        if !input.is_dir() {
            images.push(input.clone());
            continue;
        }
        let transforms =
            protocol::dataset::read_transforms(input).map_err(|e| MontageError::Read {
                path: input.clone(),
                reason: e.to_string(),
            })?;
        let frames = transforms.split_frames(protocol::dataset::Split::Train);
        let n = frames.len();
        let take = per_dataset.min(n).max(usize::from(n > 0));
        for k in 0..take {
            // Evenly along the path, first and last included.
            let i = if take == 1 {
                0
            } else {
                k * (n - 1) / (take - 1)
            };
            let path =
                protocol::dataset::resolve_image(input, &frames[i].file_path).ok_or_else(|| {
                    MontageError::Read {
                        path: input.join(&frames[i].file_path),
                        reason: "image missing".into(),
                    }
                })?;
            images.push(path);
        }
    }
    Ok(images)
}

/// Lays out `images` `columns` wide, each scaled to `tile_width` pixels wide (aspect kept; rows
/// as tall as their tallest tile), 4-pixel white gaps.
pub fn contact_sheet(
    images: &[PathBuf],
    columns: usize,
    tile_width: u32,
) -> Result<RgbImage, MontageError> {
    if images.is_empty() {
        return Err(MontageError::Empty);
    }
    if columns == 0 || tile_width == 0 {
        return Err(MontageError::BadLayout);
    }
    let tiles: Vec<RgbImage> = images
        .iter()
        .map(|path| {
            let img = image::open(path)
                .map_err(|e| MontageError::Read {
                    path: path.clone(),
                    reason: e.to_string(),
                })?
                .to_rgb8();
            let height = (u64::from(img.height()) * u64::from(tile_width)
                / u64::from(img.width().max(1)))
            .max(1) as u32;
            Ok(imageops::resize(
                &img,
                tile_width,
                height,
                imageops::FilterType::Triangle,
            ))
        })
        .collect::<Result<_, MontageError>>()?;
    const GAP: u32 = 4;
    let columns = columns.min(tiles.len());
    let row_heights: Vec<u32> = tiles
        .chunks(columns)
        .map(|row| row.iter().map(RgbImage::height).max().unwrap_or(0))
        .collect();
    let width = columns as u32 * tile_width + (columns as u32 + 1) * GAP;
    let height = row_heights.iter().sum::<u32>() + (row_heights.len() as u32 + 1) * GAP;
    let mut sheet = RgbImage::from_pixel(width, height, image::Rgb([255, 255, 255]));
    let mut y = GAP;
    for (row, row_height) in tiles.chunks(columns).zip(&row_heights) {
        for (c, tile) in row.iter().enumerate() {
            let x = GAP + c as u32 * (tile_width + GAP);
            imageops::replace(&mut sheet, tile, i64::from(x), i64::from(y));
        }
        y += row_height + GAP;
    }
    Ok(sheet)
}

/// Writes `sheet` as PNG to `out` (its folder made).
pub fn write_png(sheet: &RgbImage, out: &Path) -> Result<(), MontageError> {
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| MontageError::Write {
            path: dir.to_path_buf(),
            reason: image::ImageError::IoError(e),
        })?;
    }
    sheet
        .save_with_format(out, image::ImageFormat::Png)
        .map_err(|reason| MontageError::Write {
            path: out.to_path_buf(),
            reason,
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write(path: &Path, w: u32, h: u32, value: u8) {
        RgbImage::from_pixel(w, h, image::Rgb([value, 0, 0]))
            .save_with_format(path, image::ImageFormat::Png)
            .expect("write");
    }

    #[test]
    fn tiles_are_scaled_and_laid_out_in_rows() {
        let dir = tempfile::tempdir().expect("temp dir");
        let files: Vec<PathBuf> = (0..5)
            .map(|i| {
                let p = dir.path().join(format!("{i}.png"));
                write(&p, 200, 100, 40 * i as u8 + 10);
                p
            })
            .collect();
        let sheet = contact_sheet(&files, 3, 50).expect("sheet");
        // 3 columns of 50 + 4 gaps; 2 rows of 25 + 3 gaps.
        assert_eq!(sheet.dimensions(), (3 * 50 + 4 * 4, 2 * 25 + 3 * 4));
        // The fifth tile sits in the second row, second column.
        let p = sheet.get_pixel(4 + 50 + 4 + 25, 4 + 25 + 4 + 12);
        assert_eq!(p.0[0], 170);
        // Gaps are white.
        assert_eq!(sheet.get_pixel(1, 1).0, [255, 255, 255]);
    }

    #[test]
    fn bad_inputs_are_errors() {
        assert!(matches!(
            contact_sheet(&[], 3, 50),
            Err(MontageError::Empty)
        ));
        let dir = tempfile::tempdir().expect("temp dir");
        let p = dir.path().join("a.png");
        write(&p, 10, 10, 1);
        assert!(matches!(
            contact_sheet(std::slice::from_ref(&p), 0, 50),
            Err(MontageError::BadLayout)
        ));
        let missing = dir.path().join("missing.png");
        assert!(matches!(
            contact_sheet(&[missing], 1, 50),
            Err(MontageError::Read { .. })
        ));
        let not_a_dataset = dir.path().join("empty");
        std::fs::create_dir(&not_a_dataset).expect("dir");
        assert!(matches!(
            collect_images(&[not_a_dataset], 4),
            Err(MontageError::Read { .. })
        ));
    }
}
