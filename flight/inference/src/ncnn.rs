//! A small safe layer over NCNN's C API (`c_api.h`), only what a detector needs: load a
//! param/bin pair, hand it an input tensor in place, run an extractor, read a float
//! output. Every handle is owned by one Rust value and freed on drop.
//!
//! Why our own FFI rather than the `ncnn-rs` crate: its build script clones NCNN from
//! GitHub (no network here; we build NCNN from the PyPI sdist, see `tools/build-ncnn.sh`),
//! it links NCNN as a shared library, and its `Extractor::extract` returns 0 while leaving
//! the output empty (it writes through a temporary copy of the pointer). The C API is
//! stable and small; two dozen declarations cover it.

use crate::preprocess::InputTensor;
use std::ffi::{CStr, CString, c_char, c_int, c_void};
use std::marker::PhantomData;
use std::path::Path;

type NetPtr = *mut c_void;
type OptionPtr = *mut c_void;
type MatPtr = *mut c_void;
type ExtractorPtr = *mut c_void;

unsafe extern "C" {
    fn ncnn_version() -> *const c_char;
    fn ncnn_net_create() -> NetPtr;
    fn ncnn_net_destroy(net: NetPtr);
    fn ncnn_net_get_option(net: NetPtr) -> OptionPtr;
    fn ncnn_option_set_num_threads(opt: OptionPtr, n: c_int);
    fn ncnn_option_set_use_vulkan_compute(opt: OptionPtr, enable: c_int);
    fn ncnn_option_set_use_packing_layout(opt: OptionPtr, enable: c_int);
    fn ncnn_option_set_use_winograd_convolution(opt: OptionPtr, enable: c_int);
    fn ncnn_option_set_use_sgemm_convolution(opt: OptionPtr, enable: c_int);
    fn ncnn_option_set_use_fp16_packed(opt: OptionPtr, enable: c_int);
    fn ncnn_option_set_use_fp16_storage(opt: OptionPtr, enable: c_int);
    fn ncnn_option_set_use_fp16_arithmetic(opt: OptionPtr, enable: c_int);
    fn ncnn_net_load_param(net: NetPtr, path: *const c_char) -> c_int;
    fn ncnn_layer_create_by_type(kind: *const c_char) -> *mut c_void;
    fn ncnn_layer_destroy(layer: *mut c_void);
    fn ncnn_net_load_model(net: NetPtr, path: *const c_char) -> c_int;
    fn ncnn_net_get_input_count(net: NetPtr) -> c_int;
    fn ncnn_net_get_output_count(net: NetPtr) -> c_int;
    fn ncnn_net_get_input_name(net: NetPtr, i: c_int) -> *const c_char;
    fn ncnn_net_get_output_name(net: NetPtr, i: c_int) -> *const c_char;
    fn ncnn_extractor_create(net: NetPtr) -> ExtractorPtr;
    fn ncnn_extractor_destroy(ex: ExtractorPtr);
    fn ncnn_extractor_input(ex: ExtractorPtr, name: *const c_char, mat: MatPtr) -> c_int;
    fn ncnn_extractor_extract(ex: ExtractorPtr, name: *const c_char, mat: *mut MatPtr) -> c_int;
    fn ncnn_mat_create_external_3d(
        w: c_int,
        h: c_int,
        c: c_int,
        data: *mut c_void,
        allocator: *mut c_void,
    ) -> MatPtr;
    fn ncnn_mat_destroy(mat: MatPtr);
    fn ncnn_mat_get_dims(mat: MatPtr) -> c_int;
    fn ncnn_mat_get_w(mat: MatPtr) -> c_int;
    fn ncnn_mat_get_h(mat: MatPtr) -> c_int;
    fn ncnn_mat_get_c(mat: MatPtr) -> c_int;
    fn ncnn_mat_get_elemsize(mat: MatPtr) -> usize;
    fn ncnn_mat_get_elempack(mat: MatPtr) -> c_int;
    fn ncnn_mat_get_data(mat: MatPtr) -> *mut c_void;
}

/// NCNN's version string, e.g. `1.0.20261020`.
pub fn version() -> String {
    // SAFETY: returns a pointer to a static NUL-terminated string.
    unsafe { CStr::from_ptr(ncnn_version()) }
        .to_string_lossy()
        .into_owned()
}

#[derive(Debug, thiserror::Error)]
pub enum NcnnError {
    #[error(
        "{path}: not an NCNN param file NCNN can load (bad magic, unknown layer or truncated; NCNN's own message is on stderr)"
    )]
    Param { path: String },
    #[error("{path}: weights do not fit the param file (too short or another model's)")]
    Weights { path: String },
    #[error("{path}: not an NCNN param file we can load: {reason}")]
    CheckedParam {
        path: String,
        reason: crate::param::ModelFileError,
    },
    #[error("{path}: weights do not fit the param file: {reason}")]
    CheckedWeights {
        path: String,
        reason: crate::param::ModelFileError,
    },
    #[error("{path}: {message}")]
    Read { path: String, message: String },
    #[error("{path}: path is not valid UTF-8 without NUL bytes")]
    Path { path: String },
    #[error("no {kind} blob `{name}` in the model; it has {available:?}")]
    Blob {
        kind: &'static str,
        name: String,
        available: Vec<String>,
    },
    #[error("NCNN {step} failed (code {code})")]
    Run { step: &'static str, code: i32 },
    #[error(
        "output `{name}` is {dims}-D with elemsize {elemsize} and elempack {elempack}; expected 2-D float32"
    )]
    OutputShape {
        name: String,
        dims: i32,
        elemsize: usize,
        elempack: i32,
    },
}

fn c_path(path: &Path) -> Result<CString, NcnnError> {
    path.to_str()
        .and_then(|s| CString::new(s).ok())
        .ok_or_else(|| NcnnError::Path {
            path: path.display().to_string(),
        })
}

/// A loaded network. NCNN's `Net` may run several extractors at once from different
/// threads, so it may move between threads.
pub struct Net {
    ptr: NetPtr,
    inputs: Vec<String>,
    outputs: Vec<String>,
}

// SAFETY: the Net is only read after loading; NCNN documents concurrent extractors.
unsafe impl Send for Net {}
unsafe impl Sync for Net {}

/// NCNN's run options we expose (`[inference] threads`, `ncnn_*`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NetOptions {
    pub threads: u32,
    pub packing: bool,
    pub winograd: bool,
    pub sgemm: bool,
    pub fp16: bool,
}

impl NetOptions {
    pub fn of(cfg: &sar_interfaces::config::InferenceConfig) -> Self {
        Self {
            threads: cfg.threads,
            packing: cfg.ncnn_packing,
            winograd: cfg.ncnn_winograd,
            sgemm: cfg.ncnn_sgemm,
            fp16: cfg.ncnn_fp16,
        }
    }
}

/// Whether this NCNN build has a layer type (the layer list `tools/build-ncnn.sh` keeps).
pub fn has_layer(kind: &str) -> bool {
    let Ok(kind) = CString::new(kind) else {
        return false;
    };
    // SAFETY: NCNN returns a fresh layer (or NULL), which is destroyed at once.
    unsafe {
        let layer = ncnn_layer_create_by_type(kind.as_ptr());
        if layer.is_null() {
            return false;
        }
        ncnn_layer_destroy(layer);
    }
    true
}

/// Our check of the pair (`crate::param`) before NCNN's loader reads it.
///
/// NCNN then reads the files again, on purpose: its loader from memory
/// (`ncnn_net_load_model_memory`) takes no length and trusts the param's sizes, so a layer
/// whose reads our check cannot bound would read past the buffer, while its loader from a
/// file stops at the end. The second read is once per start (12 MB).
fn check_files(param: &Path, weights: &Path) -> Result<(), NcnnError> {
    let read = |p: &Path| {
        std::fs::read(p).map_err(|e| NcnnError::Read {
            path: p.display().to_string(),
            message: e.to_string(),
        })
    };
    let (text, bin) = (read(param)?, read(weights)?);
    match crate::param::check(&text, &bin, &has_layer) {
        Ok(_) => Ok(()),
        Err(reason @ crate::param::ModelFileError::Param { .. }) => Err(NcnnError::CheckedParam {
            path: param.display().to_string(),
            reason,
        }),
        Err(reason) => Err(NcnnError::CheckedWeights {
            path: weights.display().to_string(),
            reason,
        }),
    }
}

impl Net {
    /// Loads `param` and `weights` with the options given, once `crate::param` has found
    /// nothing wrong with them.
    pub fn load(param: &Path, weights: &Path, o: &NetOptions) -> Result<Net, NcnnError> {
        let (p, w) = (c_path(param)?, c_path(weights)?);
        check_files(param, weights)?;
        // SAFETY: a fresh net; its option is set before loading, as NCNN requires.
        let ptr = unsafe { ncnn_net_create() };
        let mut net = Net {
            ptr,
            inputs: Vec::new(),
            outputs: Vec::new(),
        };
        unsafe {
            let opt = ncnn_net_get_option(ptr);
            ncnn_option_set_num_threads(opt, o.threads.max(1) as c_int);
            ncnn_option_set_use_vulkan_compute(opt, 0);
            ncnn_option_set_use_packing_layout(opt, o.packing as c_int);
            ncnn_option_set_use_winograd_convolution(opt, o.winograd as c_int);
            ncnn_option_set_use_sgemm_convolution(opt, o.sgemm as c_int);
            for set in [
                ncnn_option_set_use_fp16_packed,
                ncnn_option_set_use_fp16_storage,
                ncnn_option_set_use_fp16_arithmetic,
            ] {
                set(opt, o.fp16 as c_int);
            }
            if ncnn_net_load_param(ptr, p.as_ptr()) != 0 {
                return Err(NcnnError::Param {
                    path: param.display().to_string(),
                });
            }
            if ncnn_net_load_model(ptr, w.as_ptr()) != 0 {
                return Err(NcnnError::Weights {
                    path: weights.display().to_string(),
                });
            }
            let name = |s: *const c_char| CStr::from_ptr(s).to_string_lossy().into_owned();
            net.inputs = (0..ncnn_net_get_input_count(ptr))
                .map(|i| name(ncnn_net_get_input_name(ptr, i)))
                .collect();
            net.outputs = (0..ncnn_net_get_output_count(ptr))
                .map(|i| name(ncnn_net_get_output_name(ptr, i)))
                .collect();
        }
        Ok(net)
    }

    /// Checks that the model has these blobs, so a wrong name fails at start, not per frame.
    pub fn check_blobs(&self, input: &str, output: &str) -> Result<(), NcnnError> {
        for (kind, name, available) in [("input", input, &self.inputs), ("output", output, &self.outputs)] {
            if !available.iter().any(|b| b == name) {
                return Err(NcnnError::Blob {
                    kind,
                    name: name.to_string(),
                    available: available.clone(),
                });
            }
        }
        Ok(())
    }

    /// Runs one forward pass: `input` into the blob `input_name`, the blob `output_name` out.
    pub fn run(&self, input_name: &CStr, input: &Mat, output_name: &CStr) -> Result<Mat<'static>, NcnnError> {
        // SAFETY: the extractor lives only in this call; the output Mat is owned by the
        // returned value (the C API allocates it even when extraction fails).
        unsafe {
            let ex = ncnn_extractor_create(self.ptr);
            let code = ncnn_extractor_input(ex, input_name.as_ptr(), input.ptr);
            if code != 0 {
                ncnn_extractor_destroy(ex);
                return Err(NcnnError::Run { step: "input", code });
            }
            let mut out: MatPtr = std::ptr::null_mut();
            let code = ncnn_extractor_extract(ex, output_name.as_ptr(), &mut out);
            ncnn_extractor_destroy(ex);
            let out = Mat {
                ptr: out,
                _data: PhantomData,
            };
            if code != 0 || out.ptr.is_null() {
                return Err(NcnnError::Run {
                    step: "extract",
                    code,
                });
            }
            Ok(out)
        }
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        // SAFETY: created by ncnn_net_create, destroyed once.
        unsafe { ncnn_net_destroy(self.ptr) }
    }
}

/// An NCNN tensor: owned (outputs, `'static`) or a view of Rust memory (inputs).
pub struct Mat<'a> {
    ptr: MatPtr,
    _data: PhantomData<&'a [f32]>,
}

// SAFETY: a Mat is plain memory with a refcount; we never share one between threads.
unsafe impl Send for Mat<'_> {}

impl<'a> Mat<'a> {
    /// A view of `t` as a 3-D NCNN Mat, no copy: NCNN reads the tensor in place.
    pub fn view(t: &'a InputTensor) -> Mat<'a> {
        assert_eq!(t.data.len(), t.cstep * 3, "tensor not filled");
        // SAFETY: the data outlives the view (the lifetime ties them); NCNN does not take
        // ownership of external data and does not write an input blob.
        let ptr = unsafe {
            ncnn_mat_create_external_3d(
                t.width as c_int,
                t.height as c_int,
                3,
                t.data.as_ptr() as *mut c_void,
                std::ptr::null_mut(),
            )
        };
        Mat {
            ptr,
            _data: PhantomData,
        }
    }

    /// (w, h, c) of the tensor.
    pub fn shape(&self) -> (usize, usize, usize) {
        // SAFETY: a live Mat.
        unsafe {
            (
                ncnn_mat_get_w(self.ptr) as usize,
                ncnn_mat_get_h(self.ptr) as usize,
                ncnn_mat_get_c(self.ptr) as usize,
            )
        }
    }

    /// The rows of a 2-D float output (row-major, `h` rows of `w`), checked.
    pub fn as_2d(&self, name: &str) -> Result<(&[f32], usize, usize), NcnnError> {
        // SAFETY: a live Mat; 2-D float32 Mats with elempack 1 are one contiguous block of
        // w * h floats (the extractor unpacks outputs to elempack 1).
        unsafe {
            let dims = ncnn_mat_get_dims(self.ptr);
            let elemsize = ncnn_mat_get_elemsize(self.ptr);
            let elempack = ncnn_mat_get_elempack(self.ptr);
            if dims != 2 || elemsize != 4 || elempack != 1 {
                return Err(NcnnError::OutputShape {
                    name: name.to_string(),
                    dims,
                    elemsize,
                    elempack,
                });
            }
            let (w, h, _) = self.shape();
            let data = ncnn_mat_get_data(self.ptr) as *const f32;
            Ok((std::slice::from_raw_parts(data, w * h), h, w))
        }
    }
}

impl Drop for Mat<'_> {
    fn drop(&mut self) {
        if !self.ptr.is_null() {
            // SAFETY: every Mat here came from the C API and is destroyed once.
            unsafe { ncnn_mat_destroy(self.ptr) }
        }
    }
}
