//! The multimodal prompt layout (qwen35.md §7.3).
//!
//! The processor writes each image as `<|vision_start|>` + n × `<|image_pad|>` + `<|vision_end|>`
//! with n = t·h·w / merge² for its grid. [`expand_image_pads`] turns a tokenised prompt with one
//! pad per image (what the chat template emits) into that layout; [`ImageLayout::scan`] checks a
//! laid-out prompt against the images (every pad run enclosed by start/end, one run per image, run
//! lengths equal to the token counts); [`crate::vision::multimodal_embeddings`] then replaces the
//! pad rows of the token embeddings, in order, by the merger outputs. Start/end tokens keep their
//! text embeddings.

use super::error::{VisionError, VisionResult};

/// The special token ids of a Qwen3.5 VLM (`config.json` top level).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ImageTokenIds {
    /// `<|image_pad|>` (`image_token_id`, 248056 in the released models).
    pub image_pad: u32,
    /// `<|video_pad|>` (`video_token_id`, 248057); videos are not supported and refused.
    pub video_pad: u32,
    /// `<|vision_start|>` (`vision_start_token_id`, 248053).
    pub vision_start: u32,
    /// `<|vision_end|>` (`vision_end_token_id`, 248054).
    pub vision_end: u32,
}

impl ImageTokenIds {
    /// The ids of the released Qwen3.5 checkpoints.
    pub const QWEN35: Self = Self {
        image_pad: 248_056,
        video_pad: 248_057,
        vision_start: 248_053,
        vision_end: 248_054,
    };
}

/// Lays out image placeholders: each maximal run of `<|image_pad|>` tokens in `ids` stands for
/// one image, in order. A run of one token (what the chat template emits) becomes
/// `tokens_per_image[k]` copies; a longer run is kept as it is (an already laid-out prompt, checked
/// later by [`ImageLayout::scan`]). The number of runs must equal the number of images.
pub fn expand_image_pads(
    ids: &[u32],
    image_pad: u32,
    tokens_per_image: &[usize],
) -> VisionResult<Vec<u32>> {
    let runs = ids
        .iter()
        .enumerate()
        .filter(|&(i, &t)| t == image_pad && (i == 0 || ids[i - 1] != image_pad))
        .count();
    if runs != tokens_per_image.len() {
        return Err(VisionError::ImageCount {
            images: tokens_per_image.len(),
            blocks: runs,
        });
    }
    let mut out = Vec::with_capacity(ids.len() + tokens_per_image.iter().sum::<usize>());
    let (mut i, mut next) = (0, 0);
    while i < ids.len() {
        if ids[i] != image_pad {
            out.push(ids[i]);
            i += 1;
            continue;
        }
        let len = ids[i..].iter().take_while(|&&t| t == image_pad).count();
        let n = if len == 1 {
            tokens_per_image[next]
        } else {
            len
        };
        out.extend(std::iter::repeat_n(image_pad, n));
        next += 1;
        i += len;
    }
    Ok(out)
}

/// Where each image's pad tokens sit in a laid-out prompt.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ImageLayout {
    /// Per image, (first pad token index, pad count), in prompt order.
    pub blocks: Vec<(usize, usize)>,
}

impl ImageLayout {
    /// Checks `ids` against the images' grids: every maximal run of pad tokens sits directly
    /// between `<|vision_start|>` and `<|vision_end|>`, there is one run per image, and run k has
    /// t·h·w/merge² tokens for grid k. `labels` name the images in errors (same length as `grids`).
    pub fn scan(
        ids: &[u32],
        tokens: ImageTokenIds,
        grids: &[[usize; 3]],
        labels: &[&str],
        merge_size: usize,
    ) -> VisionResult<Self> {
        if let Some(pos) = ids.iter().position(|&t| t == tokens.video_pad) {
            return Err(VisionError::Layout {
                position: pos,
                message: "<|video_pad|> found; videos are not supported".to_string(),
            });
        }
        let mut runs = Vec::new();
        let mut i = 0;
        while i < ids.len() {
            if ids[i] != tokens.image_pad {
                i += 1;
                continue;
            }
            let start = i;
            while i < ids.len() && ids[i] == tokens.image_pad {
                i += 1;
            }
            if start == 0 || ids[start - 1] != tokens.vision_start {
                return Err(VisionError::Layout {
                    position: start,
                    message: "<|image_pad|> run is not preceded by <|vision_start|>".to_string(),
                });
            }
            if i == ids.len() || ids[i] != tokens.vision_end {
                return Err(VisionError::Layout {
                    position: i.min(ids.len().saturating_sub(1)),
                    message: "<|image_pad|> run is not followed by <|vision_end|>".to_string(),
                });
            }
            runs.push((start, i - start));
        }
        if runs.len() != grids.len() {
            return Err(VisionError::ImageCount {
                images: grids.len(),
                blocks: runs.len(),
            });
        }
        for (k, (&(start, found), grid)) in runs.iter().zip(grids).enumerate() {
            let expected = grid[0] * (grid[1] / merge_size) * (grid[2] / merge_size);
            if expected != found {
                return Err(VisionError::PadCount {
                    block: k,
                    start,
                    image: labels
                        .get(k)
                        .map_or_else(|| format!("{k}"), |l| l.to_string()),
                    grid: *grid,
                    expected,
                    found,
                });
            }
        }
        Ok(Self { blocks: runs })
    }

    /// Total pad tokens.
    pub fn pad_tokens(&self) -> usize {
        self.blocks.iter().map(|b| b.1).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const T: ImageTokenIds = ImageTokenIds {
        image_pad: 250,
        video_pad: 251,
        vision_start: 248,
        vision_end: 249,
    };

    #[test]
    fn expand_then_scan() {
        let ids = [1, 2, 248, 250, 249, 7, 248, 250, 249, 10];
        let grids = [[1, 4, 2], [1, 2, 4]];
        let ids = expand_image_pads(&ids, 250, &[2, 2]).unwrap();
        assert_eq!(
            ids,
            vec![1, 2, 248, 250, 250, 249, 7, 248, 250, 250, 249, 10]
        );
        let layout = ImageLayout::scan(&ids, T, &grids, &["a", "b"], 2).unwrap();
        assert_eq!(layout.blocks, vec![(3, 2), (8, 2)]);
    }

    #[test]
    fn more_images_than_blocks_and_the_reverse_are_errors() {
        let one = [1, 248, 250, 249];
        let e = expand_image_pads(&one, 250, &[1, 1]).unwrap_err();
        assert!(
            matches!(
                e,
                VisionError::ImageCount {
                    images: 2,
                    blocks: 1
                }
            ),
            "{e}"
        );
        let e = expand_image_pads(&[1, 248, 250, 249, 248, 250, 249], 250, &[1]).unwrap_err();
        assert!(
            matches!(
                e,
                VisionError::ImageCount {
                    images: 1,
                    blocks: 2
                }
            ),
            "{e}"
        );
        let e = ImageLayout::scan(&one, T, &[[1, 2, 2], [1, 2, 2]], &["a", "b"], 2).unwrap_err();
        assert!(
            matches!(
                e,
                VisionError::ImageCount {
                    images: 2,
                    blocks: 1
                }
            ),
            "{e}"
        );
        let e = ImageLayout::scan(&one, T, &[], &[], 2).unwrap_err();
        assert!(
            matches!(
                e,
                VisionError::ImageCount {
                    images: 0,
                    blocks: 1
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn wrong_pad_count_names_the_image() {
        let ids = [248, 250, 250, 250, 249];
        let e = ImageLayout::scan(&ids, T, &[[1, 4, 4]], &["cam_high.png"], 2).unwrap_err();
        assert!(
            matches!(
                e,
                VisionError::PadCount {
                    expected: 4,
                    found: 3,
                    ..
                }
            ),
            "{e}"
        );
        assert!(e.to_string().contains("cam_high.png"), "{e}");
    }

    #[test]
    fn malformed_blocks_are_errors() {
        assert!(matches!(
            ImageLayout::scan(&[250, 249], T, &[[1, 2, 2]], &[], 2),
            Err(VisionError::Layout { .. })
        ));
        assert!(matches!(
            ImageLayout::scan(&[248, 250], T, &[[1, 2, 2]], &[], 2),
            Err(VisionError::Layout { .. })
        ));
        assert!(matches!(
            ImageLayout::scan(&[248, 250, 7], T, &[[1, 2, 2]], &[], 2),
            Err(VisionError::Layout { .. })
        ));
        assert!(matches!(
            ImageLayout::scan(&[251], T, &[], &[], 2),
            Err(VisionError::Layout { .. })
        ));
    }
}
