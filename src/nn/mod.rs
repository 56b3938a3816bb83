//! The pose-estimator network and the ops it needs, fused on the CPU and on a CUDA device: im2col + GEMM
//! convolution, max-pool with a correct backward, ReLU, BatchNorm, ResNet18/34 with torchvision's names, the
//! two-head stage network, ImageNet weight loading and an Adam whose state is kept in plain buffers on the
//! parameters' device and saved exactly.

pub mod activation;
pub mod adam;
pub mod batch_norm;
pub mod conv;
pub mod conv_forward_grads;
pub mod kernel_geometry;
mod kernels;
pub mod pool;
pub mod pretrained;
pub mod refiner;
pub mod resnet;
