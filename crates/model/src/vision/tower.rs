//! The Qwen3.5 vision tower (`model.visual`, qwen35.md §7.2): a ViT over patch rows in 2×2
//! merge-block order, without DeepStack.
//!
//! 1. patch embed: the Conv3d (kernel = stride = T×P×P) as a linear over C·T·P·P values, with bias
//! 2. + learned position table (side×side) resampled bilinearly, align_corners=True, per patch
//! 3. blocks (pre-LayerNorm, eps 1e-6): x += proj(Attn(norm1 x)), x += fc2(gelu_tanh(fc1(norm2 x)));
//!    qkv with bias, 2D axial rotary over the whole head dim, attention bidirectional within each
//!    image frame and never across images
//! 4. merger: LayerNorm per patch → concat each 2×2 block (4·Vh) → fc1 → erf GELU → fc2 → out_hidden
//!
//! The position-table weights and the rotary tables depend only on the grids and are computed on
//! the host, like the text model's cos/sin tables.

use crate::config::Qwen35VisionConfig;
use crate::nn::{LayerNorm, Linear};
use crate::weights::WeightHandle;
use crate::{AttentionMask, Device, Error, Result, RopeFrequencies, Taps, Tensor};

const LAYER_NORM_EPS: f32 = 1e-6;

/// One image's (or video frame group's) grid in patches: (t, h, w).
pub type Grid = [usize; 3];

/// (row, col) of every patch of a grid in merge-block order (block raster, then the merge×merge
/// patches of the block in raster), repeated for each of the t frames.
pub fn patch_coordinates(grid: Grid, merge: usize) -> Vec<(usize, usize)> {
    let [t, h, w] = grid;
    let mut out = Vec::with_capacity(t * h * w);
    for _ in 0..t {
        for bh in 0..h / merge {
            for bw in 0..w / merge {
                for mh in 0..merge {
                    for mw in 0..merge {
                        out.push((bh * merge + mh, bw * merge + mw));
                    }
                }
            }
        }
    }
    out
}

/// Two taps of one axis for align_corners=True linear interpolation of a `side`-long table at
/// index `i` of `size` (transformers `_interpolation_axis_taps_weights`, f32).
fn axis_taps(i: usize, size: usize, side: usize) -> ([usize; 2], [f32; 2]) {
    let src = (i as f32 * (side - 1) as f32) / (size.max(2) - 1) as f32;
    let floor = src.floor();
    let mut taps = [0; 2];
    let mut weights = [0.0; 2];
    for o in 0..2 {
        taps[o] = ((floor as usize) + o).min(side - 1);
        weights[o] = (1.0 - (src - floor - o as f32).abs()).max(0.0);
    }
    (taps, weights)
}

/// Learned position embeddings for every patch of `grids` (merge-block order), bilinearly
/// interpolated from a `side`×`side` table of `width`-wide rows (row-major `table`).
pub fn interpolate_pos_embed(
    table: &[f32],
    side: usize,
    width: usize,
    grids: &[Grid],
    merge: usize,
) -> Vec<f32> {
    let total: usize = grids.iter().map(|g| g.iter().product::<usize>()).sum();
    let mut out = Vec::with_capacity(total * width);
    for &grid in grids {
        for (r, c) in patch_coordinates(grid, merge) {
            let (ht, hw) = axis_taps(r, grid[1], side);
            let (wt, ww) = axis_taps(c, grid[2], side);
            let taps = [
                (ht[0], wt[0]),
                (ht[0], wt[1]),
                (ht[1], wt[0]),
                (ht[1], wt[1]),
            ];
            let weights = [hw[0] * ww[0], hw[0] * ww[1], hw[1] * ww[0], hw[1] * ww[1]];
            let start = out.len();
            out.resize(start + width, 0.0);
            for ((tr, tc), wgt) in taps.into_iter().zip(weights) {
                let row = &table[(tr * side + tc) * width..(tr * side + tc + 1) * width];
                for (o, v) in out[start..].iter_mut().zip(row) {
                    *o += v * wgt;
                }
            }
        }
    }
    out
}

/// Axial rotary tables (cos, sin), each [patches, head_dim]: per patch at (r, c) the angles
/// [r·f, c·f] (f = θ^(−2j/(head_dim/2)), j < head_dim/4) written twice, so the whole head dim
/// rotates with NeoX pairing.
/// `rounding` mirrors the text stack's option: the official bf16 construction also rounds the
/// tower's `inv_freq` buffer.
pub fn axial_rotary(
    grids: &[Grid],
    merge: usize,
    head_dim: usize,
    theta: f64,
    rounding: RopeFrequencies,
) -> (Vec<f32>, Vec<f32>) {
    let spatial = head_dim / 2;
    let inv_freq: Vec<f32> = (0..spatial)
        .step_by(2)
        .map(|j| {
            let f = 1.0 / (theta as f32).powf(j as f32 / spatial as f32);
            match rounding {
                RopeFrequencies::Exact => f,
                RopeFrequencies::Bf16Rounded => half::bf16::from_f32(f).to_f32(),
            }
        })
        .collect();
    let nf = inv_freq.len();
    let mut cos = Vec::new();
    let mut sin = Vec::new();
    for &grid in grids {
        for (r, c) in patch_coordinates(grid, merge) {
            let mut row_c = vec![0f32; head_dim];
            let mut row_s = vec![0f32; head_dim];
            for (j, f) in inv_freq.iter().enumerate() {
                for (axis, pos) in [r, c].into_iter().enumerate() {
                    // Angle in f32 as torch forms it; cos/sin evaluated exactly, then rounded.
                    let (s, co) = ((pos as f32 * f) as f64).sin_cos();
                    for half in 0..2 {
                        let k = half * spatial + axis * nf + j;
                        row_c[k] = co as f32;
                        row_s[k] = s as f32;
                    }
                }
            }
            cos.extend(row_c);
            sin.extend(row_s);
        }
    }
    (cos, sin)
}

/// One pre-LN ViT block (`blocks.N`).
#[derive(Clone, Debug)]
pub struct VisionBlock {
    norm1: LayerNorm,
    qkv: Linear,
    proj: Linear,
    norm2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    heads: usize,
    head_dim: usize,
}

impl VisionBlock {
    /// Loads `blocks.N` under `w`.
    pub fn load(w: &WeightHandle<'_>, cfg: &Qwen35VisionConfig) -> Result<Self> {
        let (vh, vi) = (cfg.hidden_size, cfg.intermediate_size);
        Ok(VisionBlock {
            norm1: LayerNorm::load(&w.pp("norm1"), vh, LAYER_NORM_EPS)?,
            qkv: Linear::load(&w.pp("attn").pp("qkv"), 3 * vh, vh, true)?,
            proj: Linear::load(&w.pp("attn").pp("proj"), vh, vh, true)?,
            norm2: LayerNorm::load(&w.pp("norm2"), vh, LAYER_NORM_EPS)?,
            fc1: Linear::load(&w.pp("mlp").pp("linear_fc1"), vi, vh, true)?,
            fc2: Linear::load(&w.pp("mlp").pp("linear_fc2"), vh, vi, true)?,
            heads: cfg.num_heads,
            head_dim: vh / cfg.num_heads,
        })
    }

    /// x [N, Vh] → x [N, Vh]; `segments` are the per-frame patch counts.
    pub fn forward(
        &self,
        x: &Tensor,
        cos: &Tensor,
        sin: &Tensor,
        segments: &[usize],
    ) -> Result<Tensor> {
        let n = x.dim(0)?;
        let (nh, hd) = (self.heads, self.head_dim);
        // 1. qkv: [N, 3·Vh] = [q | k | v], each (heads, head_dim).
        let qkv = self
            .qkv
            .forward(&self.norm1.forward(x)?)?
            .reshape([n, 3, nh * hd])?;
        let part = |i: usize| qkv.narrow(1, i, 1)?.reshape([n, nh, hd]);
        // 2. axial rotary over the full head dim on q and k.
        let q = part(0)?.rope(cos, sin, hd)?;
        let k = part(1)?.rope(cos, sin, hd)?;
        let v = part(2)?;
        // 3. bidirectional attention inside each frame of each image.
        let attn = Tensor::attention(
            &q,
            &k,
            &v,
            AttentionMask::Segments(segments),
            (hd as f32).powf(-0.5),
        )?;
        let x = x.add(&self.proj.forward(&attn.reshape([n, nh * hd])?)?)?;
        // 4. tanh-GELU MLP.
        let mlp = self
            .fc2
            .forward(&self.fc1.forward(&self.norm2.forward(&x)?)?.gelu_tanh()?)?;
        x.add(&mlp)
    }
}

/// The patch merger (`merger`, use_postshuffle_norm = False).
#[derive(Clone, Debug)]
pub struct PatchMerger {
    norm: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    unit: usize,
}

impl PatchMerger {
    fn load(w: &WeightHandle<'_>, cfg: &Qwen35VisionConfig) -> Result<Self> {
        let unit = cfg.spatial_merge_size * cfg.spatial_merge_size;
        let merged = cfg.hidden_size * unit;
        Ok(PatchMerger {
            norm: LayerNorm::load(&w.pp("norm"), cfg.hidden_size, LAYER_NORM_EPS)?,
            fc1: Linear::load(&w.pp("linear_fc1"), merged, merged, true)?,
            fc2: Linear::load(&w.pp("linear_fc2"), cfg.out_hidden_size, merged, true)?,
            unit,
        })
    }

    fn forward(&self, x: &Tensor, taps: &mut Option<&mut Taps>) -> Result<Tensor> {
        let [n, vh] = *x.dims() else {
            return Err(Error::Shape(format!(
                "merger input must be [N, Vh], got {:?}",
                x.dims()
            )));
        };
        let normed = self.norm.forward(x)?;
        tap(taps, "vision.merger.norm", &normed);
        // Consecutive rows are one merge block: [N, Vh] → [N/4, 4·Vh].
        let h = self
            .fc1
            .forward(&normed.reshape([n / self.unit, vh * self.unit])?)?;
        tap(taps, "vision.merger.fc1", &h);
        self.fc2.forward(&h.gelu_erf()?)
    }
}

fn tap(taps: &mut Option<&mut Taps>, name: &str, t: &Tensor) {
    if let Some(taps) = taps.as_deref_mut() {
        taps.record(name, t);
    }
}

/// `Qwen3_5VisionModel`.
#[derive(Clone, Debug)]
pub struct VisionTower {
    patch_embed: Linear,
    pos_table: Vec<f32>,
    side: usize,
    /// The blocks.
    pub blocks: Vec<VisionBlock>,
    merger: PatchMerger,
    config: Qwen35VisionConfig,
    device: Device,
    rope_frequencies: RopeFrequencies,
}

impl VisionTower {
    /// Loads `model.visual` (the handle `w` points there) for a checked config.
    pub fn load(w: &WeightHandle<'_>, cfg: &Qwen35VisionConfig) -> Result<Self> {
        check_config(cfg)?;
        let (vh, t, p) = (cfg.hidden_size, cfg.temporal_patch_size, cfg.patch_size);
        let patch_dim = cfg.in_channels * t * p * p;
        let pe = w.pp("patch_embed").pp("proj");
        let weight = pe
            .get("weight", &[vh, cfg.in_channels, t, p, p])?
            .reshape([vh, patch_dim])?;
        let bias = pe.get_f32("bias", &[vh])?;
        let side = (cfg.num_position_embeddings as f64).sqrt() as usize;
        // The table is interpolated on the host per grid. A weight the checkpoint lacks is a
        // data-less placeholder the load report lists with every other problem; the tower is then
        // never run, so an empty table stands in for it here.
        let pos_table = match w
            .pp("pos_embed")
            .get_f32("weight", &[cfg.num_position_embeddings, vh])?
            .to_vec_f32()
        {
            Ok(table) => table,
            Err(Error::AbsentWeight { .. }) => Vec::new(),
            Err(e) => return Err(e),
        };
        let blocks = (0..cfg.depth)
            .map(|i| VisionBlock::load(&w.pp("blocks").pp(i), cfg))
            .collect::<Result<Vec<_>>>()?;
        Ok(VisionTower {
            patch_embed: Linear {
                weight,
                bias: Some(bias),
            },
            pos_table,
            side,
            blocks,
            merger: PatchMerger::load(&w.pp("merger"), cfg)?,
            config: cfg.clone(),
            device: w.device(),
            rope_frequencies: RopeFrequencies::Exact,
        })
    }

    /// Sets how the axial rotary frequencies are rounded (exact by default).
    pub fn with_rope_frequencies(mut self, rounding: RopeFrequencies) -> Self {
        self.rope_frequencies = rounding;
        self
    }

    /// The config.
    pub fn config(&self) -> &Qwen35VisionConfig {
        &self.config
    }

    /// Values per patch row: C·T·P·P.
    pub fn patch_dim(&self) -> usize {
        let c = &self.config;
        c.in_channels * c.temporal_patch_size * c.patch_size * c.patch_size
    }

    /// Merged tokens each grid gives (t·h·w / merge²).
    pub fn tokens(&self, grid: Grid) -> usize {
        let m = self.config.spatial_merge_size;
        grid[0] * (grid[1] / m) * (grid[2] / m)
    }

    /// Runs the tower over the patch rows of all images ([Σ t·h·w, C·T·P·P], images concatenated
    /// in order) and returns the merger outputs [Σ tokens, out_hidden], images in order.
    /// Taps: `vision.patch_embed`, `vision.pos_embed`, `vision.embed`, `vision.block.N`,
    /// `vision.merger.norm`, `vision.merger.fc1`, `vision.merger`.
    pub fn forward(
        &self,
        pixel_values: &Tensor,
        grids: &[Grid],
        mut taps: Option<&mut Taps>,
    ) -> Result<Tensor> {
        let cfg = &self.config;
        let (m, vh) = (cfg.spatial_merge_size, cfg.hidden_size);
        let rows = self.check_input(pixel_values, grids)?;
        // 1. patch embed (Conv3d as linear, with bias).
        let x = self.patch_embed.forward(pixel_values)?;
        tap(&mut taps, "vision.patch_embed", &x);
        // 2. + bilinear (align_corners=True) position table, merge-block order.
        let pos = Tensor::from_f32(
            interpolate_pos_embed(&self.pos_table, self.side, vh, grids, m),
            [rows, vh],
            &self.device,
        )?;
        tap(&mut taps, "vision.pos_embed", &pos);
        let mut x = x.add(&pos)?;
        tap(&mut taps, "vision.embed", &x);
        // 3. blocks, attention restricted to each frame of each image.
        let head_dim = vh / cfg.num_heads;
        let (cos, sin) = axial_rotary(grids, m, head_dim, cfg.rope_theta(), self.rope_frequencies);
        let cos = Tensor::from_f32(cos, [rows, head_dim], &self.device)?;
        let sin = Tensor::from_f32(sin, [rows, head_dim], &self.device)?;
        let segments: Vec<usize> = grids
            .iter()
            .flat_map(|g| std::iter::repeat_n(g[1] * g[2], g[0]))
            .collect();
        for (i, block) in self.blocks.iter().enumerate() {
            x = block.forward(&x, &cos, &sin, &segments)?;
            tap(&mut taps, &format!("vision.block.{i}"), &x);
        }
        // 4. merger: LN → 2×2 concat → fc1 → erf GELU → fc2.
        let out = self.merger.forward(&x, &mut taps)?;
        tap(&mut taps, "vision.merger", &out);
        Ok(out)
    }

    fn check_input(&self, pixel_values: &Tensor, grids: &[Grid]) -> Result<usize> {
        let m = self.config.spatial_merge_size;
        if grids.is_empty() {
            return Err(Error::Input("the vision tower got no images".into()));
        }
        for (i, g) in grids.iter().enumerate() {
            if g.contains(&0) || g[1] % m != 0 || g[2] % m != 0 {
                return Err(Error::Input(format!(
                    "image {i}: grid {g:?} (t, h, w) must be positive with h and w multiples of the merge size {m}"
                )));
            }
        }
        let rows: usize = grids.iter().map(|g| g.iter().product::<usize>()).sum();
        if pixel_values.dims() != [rows, self.patch_dim()] {
            return Err(Error::Input(format!(
                "pixel_values {:?} do not match the grids {grids:?}: expected [{rows}, {}] (rows = Σ t·h·w, C·T·P·P values each)",
                pixel_values.dims(),
                self.patch_dim()
            )));
        }
        Ok(rows)
    }
}

/// Refuses configs the tower cannot run, naming the field.
pub fn check_config(cfg: &Qwen35VisionConfig) -> Result<()> {
    let bad = |msg: String| {
        Err(Error::Config {
            path: "vision_config".into(),
            msg,
        })
    };
    if cfg.hidden_act != "gelu_pytorch_tanh" {
        return bad(format!(
            "hidden_act is \"{}\", expected \"gelu_pytorch_tanh\"",
            cfg.hidden_act
        ));
    }
    if cfg.in_channels != 3 {
        return bad(format!(
            "in_channels is {}, expected 3 (RGB)",
            cfg.in_channels
        ));
    }
    if cfg.num_heads == 0
        || !cfg.hidden_size.is_multiple_of(cfg.num_heads)
        || !(cfg.hidden_size / cfg.num_heads).is_multiple_of(4)
    {
        return bad(format!(
            "hidden_size {} / num_heads {} must give a head dim that is a multiple of 4 (axial rotary)",
            cfg.hidden_size, cfg.num_heads
        ));
    }
    let side = (cfg.num_position_embeddings as f64).sqrt() as usize;
    if side < 2 || side * side != cfg.num_position_embeddings {
        return bad(format!(
            "num_position_embeddings {} is not a square of side ≥ 2",
            cfg.num_position_embeddings
        ));
    }
    for (field, v) in [
        ("patch_size", cfg.patch_size),
        ("temporal_patch_size", cfg.temporal_patch_size),
        ("spatial_merge_size", cfg.spatial_merge_size),
        ("depth", cfg.depth),
    ] {
        if v == 0 {
            return bad(format!("{field} must be at least 1"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coordinates_are_in_merge_block_order() {
        let c = patch_coordinates([1, 2, 4], 2);
        assert_eq!(
            c,
            vec![
                (0, 0),
                (0, 1),
                (1, 0),
                (1, 1),
                (0, 2),
                (0, 3),
                (1, 2),
                (1, 3)
            ]
        );
        assert_eq!(patch_coordinates([2, 2, 2], 2).len(), 8);
    }

    #[test]
    fn align_corners_taps_hit_the_table_corners() {
        assert_eq!(axis_taps(0, 6, 8), ([0, 1], [1.0, 0.0]));
        let (t, w) = axis_taps(5, 6, 8);
        assert_eq!(t, [7, 7]);
        assert_eq!(w[0], 1.0);
        // A single row maps to the first table row.
        assert_eq!(axis_taps(0, 1, 8), ([0, 1], [1.0, 0.0]));
    }

    #[test]
    fn rotary_layout_is_h_then_w_twice() {
        let (cos, sin) = axial_rotary(&[[1, 2, 2]], 2, 8, 10_000.0, RopeFrequencies::Exact);
        // Patch 3 is (1, 1); head_dim 8 → 2 frequencies [1, 0.01]: [r f0, r f1, c f0, c f1] × 2.
        let row = &sin[3 * 8..4 * 8];
        let want = [1f64.sin(), 0.01f64.sin(), 1f64.sin(), 0.01f64.sin()];
        for k in 0..8 {
            assert!((row[k] as f64 - want[k % 4]).abs() < 1e-6, "{k}: {row:?}");
        }
        assert_eq!(&cos[..8], &[1.0; 8]);
    }
}
