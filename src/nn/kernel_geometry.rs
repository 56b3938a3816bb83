//! The window geometry the network's CUDA kernels take (`Window` in `kernels/dprost.cu`) for a convolution or
//! a max-pool, built without the `cuda` feature so that the host tests pass the launchers' own.

use super::kernels::ConvGeometry;
use candle_core::{Result, Shape};

/// Batch, channels, input size, window size, stride, padding and output size, as C ints.
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KernelGeometry {
    pub b: i32,
    pub c: i32,
    pub h: i32,
    pub w: i32,
    pub kh: i32,
    pub kw: i32,
    pub stride: i32,
    pub pad: i32,
    pub ho: i32,
    pub wo: i32,
}

impl KernelGeometry {
    /// The geometry of convolving input of shape `x` `[B, C, H, W]` with a kernel of shape `w` `[O, C, kh, kw]`.
    pub fn conv(x: &Shape, w: &Shape, stride: usize, pad: usize) -> Result<Self> {
        let (b, c, h, wd) = x.dims4()?;
        let (_, _, kh, kw) = w.dims4()?;
        Self::of(&ConvGeometry::new([b, c, h, wd], kh, kw, stride, pad)?)
    }

    /// The geometry of max-pooling `[B, C, H, W]` input of `dims` with a square `kernel`, `stride` and
    /// `padding`.
    pub fn pool(dims: [usize; 4], kernel: usize, stride: usize, padding: usize) -> Result<Self> {
        Self::of(&ConvGeometry::new(dims, kernel, kernel, stride, padding)?)
    }

    pub(crate) fn of(g: &ConvGeometry) -> Result<Self> {
        let int = |v: usize| {
            i32::try_from(v)
                .map_err(|_| candle_core::Error::Msg(format!("window geometry: {v} is too large")))
        };
        Ok(KernelGeometry {
            b: int(g.b)?,
            c: int(g.c)?,
            h: int(g.h)?,
            w: int(g.w)?,
            kh: int(g.kh)?,
            kw: int(g.kw)?,
            stride: int(g.stride)?,
            pad: int(g.pad)?,
            ho: int(g.ho)?,
            wo: int(g.wo)?,
        })
    }

    /// Rows of a convolution's column matrix: C·kh·kw.
    pub fn k(&self) -> usize {
        (self.c * self.kh * self.kw) as usize
    }

    /// Output pixels per image.
    pub fn l(&self) -> usize {
        (self.ho * self.wo) as usize
    }

    /// Columns of a convolution's column matrix: B·L.
    pub fn n(&self) -> usize {
        self.b as usize * self.l()
    }
}
