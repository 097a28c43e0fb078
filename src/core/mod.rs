//! Pure numeric core: DTW, k-means, GMM, GMR, HMMs, spectral symbols, agreement metrics.
//! No UI and no file I/O here. Long fits take `&mut dyn FnMut(Progress) -> ControlFlow<()>`.

pub mod progress;

// core-a: DTW, k-means, GMM, GMR, surgeme-model concatenation.
pub mod concat;
pub mod dtw;
pub mod gmm;
pub mod gmr;
pub mod kmeans;
pub mod lda;
pub mod linalg;

// core-b: HMMs, sliding-window FFT symbols, agreement metrics.
pub mod hmm;
pub mod metrics;
pub mod spectral;
pub mod svm;

// Frame classifier of the hybrid segmenter.
pub mod mlp;
