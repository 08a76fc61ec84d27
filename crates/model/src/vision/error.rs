//! Errors of image input, preprocessing and the multimodal prompt. Every message names the image
//! (its label: a path, a camera key, or `image N`), the dimension or field that is wrong, the value
//! found and the value expected.

/// What can go wrong between an image file and the multimodal prefix.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// A file could not be read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The underlying error.
        #[source]
        source: std::io::Error,
    },
    /// The bytes are not a decodable JPEG or PNG image.
    #[error("image {image}: cannot decode: {message}")]
    Decode {
        /// The image label.
        image: String,
        /// What the decoder said.
        message: String,
    },
    /// Height or width is zero.
    #[error(
        "image {image}: empty image ({height}x{width} HxW); both sides must be at least 1 pixel"
    )]
    Empty {
        /// The image label.
        image: String,
        /// Height found.
        height: usize,
        /// Width found.
        width: usize,
    },
    /// A channel count other than 1 (mono), 3 (RGB/BGR) or 4 (RGBA/BGRA).
    #[error(
        "image {image}: unsupported channel count {channels} for {format}; expected {expected}"
    )]
    Channels {
        /// The image label.
        image: String,
        /// Channels found.
        channels: usize,
        /// The pixel format that was asked for.
        format: String,
        /// The channel count(s) accepted.
        expected: String,
    },
    /// The pixel buffer does not have height·width·channels elements.
    #[error("image {image}: buffer has {found} values, expected {expected} ({height}x{width}x{channels})")]
    BufferSize {
        /// The image label.
        image: String,
        /// Height.
        height: usize,
        /// Width.
        width: usize,
        /// Channels.
        channels: usize,
        /// height·width·channels.
        expected: usize,
        /// Length found.
        found: usize,
    },
    /// `smart_resize` refuses aspect ratios above 200 (as the Qwen processor does).
    #[error(
        "image {image}: aspect ratio {ratio:.3} of {height}x{width} (HxW) is above the limit 200"
    )]
    AspectRatio {
        /// The image label.
        image: String,
        /// Height.
        height: usize,
        /// Width.
        width: usize,
        /// max(h, w) / min(h, w).
        ratio: f64,
    },
    /// The image (after resizing) does not cover one merge block of `factor`×`factor` pixels.
    #[error(
        "image {image}: {height}x{width} (HxW) is smaller than one merge block; each side must be at least \
         {factor} pixels (patch_size x merge_size)"
    )]
    TooSmall {
        /// The image label.
        image: String,
        /// Height.
        height: usize,
        /// Width.
        width: usize,
        /// patch_size · merge_size.
        factor: usize,
    },
    /// An image handed to patchify directly has a side that is not a multiple of the merge block.
    #[error(
        "image {image}: {height}x{width} (HxW) cannot be patchified; both sides must be multiples of {factor} \
         (patch_size x merge_size)"
    )]
    NotMultiple {
        /// The image label.
        image: String,
        /// Height.
        height: usize,
        /// Width.
        width: usize,
        /// patch_size · merge_size.
        factor: usize,
    },
    /// A preprocessing or vision configuration value is unusable.
    #[error("config {field}: {message}")]
    Config {
        /// The JSON key.
        field: String,
        /// What is wrong and what was expected.
        message: String,
    },
    /// A prompt has a different number of image placeholder blocks than there are images.
    #[error("prompt has {blocks} image block(s) (<|vision_start|> <|image_pad|>… <|vision_end|>) but {images} image(s) were given")]
    ImageCount {
        /// Images given.
        images: usize,
        /// Image blocks found in the prompt.
        blocks: usize,
    },
    /// A run of image pad tokens does not match the number of tokens its image produces.
    #[error(
        "prompt image block {block} (token {start}) has {found} <|image_pad|> token(s) but image {image} with grid \
         {grid:?} (t, h, w) gives {expected}"
    )]
    PadCount {
        /// Index of the block in the prompt.
        block: usize,
        /// Token index where the run starts.
        start: usize,
        /// The image label.
        image: String,
        /// The image's grid (t, h, w) in patches.
        grid: [usize; 3],
        /// Tokens the image gives (t·h·w / merge²).
        expected: usize,
        /// Pad tokens found.
        found: usize,
    },
    /// Prompt token layout is malformed (e.g. a pad token outside a vision block, an unclosed block).
    #[error("prompt token {position}: {message}")]
    Layout {
        /// Token index.
        position: usize,
        /// What is wrong.
        message: String,
    },
}

/// Result with [`VisionError`].
pub type VisionResult<T> = std::result::Result<T, VisionError>;
