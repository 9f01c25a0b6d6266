//! Links the static NCNN that `tools/build-ncnn.sh` builds into `<workspace>/.ncnn`
//! (or, cross-building, `<workspace>/.ncnn-<target>`; or the one `NCNN_DIR` names), with
//! the C++ runtime and OpenMP it needs.

use std::path::PathBuf;

fn main() {
    println!("cargo:rerun-if-env-changed=NCNN_DIR");
    let target = std::env::var("TARGET").unwrap();
    let cross = target != std::env::var("HOST").unwrap();
    let dir = std::env::var_os("NCNN_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            let workspace = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap()).join("../..");
            workspace.join(if cross {
                format!(".ncnn-{target}")
            } else {
                ".ncnn".to_string()
            })
        });
    let lib = ["lib", "lib64"]
        .iter()
        .map(|d| dir.join(d))
        .find(|d| d.join("libncnn.a").exists())
        .unwrap_or_else(|| {
            panic!(
                "NCNN is not built for {target}: no libncnn.a under {}. Run {} (it builds NCNN \
                 in a few minutes) or point NCNN_DIR at an NCNN install.",
                dir.display(),
                if cross {
                    "tools/build-pi.sh"
                } else {
                    "tools/setup.sh"
                }
            )
        });
    println!("cargo:rerun-if-changed={}", lib.join("libncnn.a").display());
    println!("cargo:rustc-link-search=native={}", lib.display());
    println!("cargo:rustc-link-lib=static=ncnn");
    println!("cargo:rustc-link-lib=dylib=stdc++");
    println!("cargo:rustc-link-lib=dylib=gomp");
}
