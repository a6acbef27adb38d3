//! The committed C header is what cbindgen makes of the code now: regenerated from
//! src/ffi.rs and the wire types, and compared byte for byte. `MSR_REGENERATE=1` writes
//! it instead (then commit the change).

use std::path::Path;

#[test]
fn the_committed_header_is_generated_from_the_code() {
    let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config =
        cbindgen::Config::from_file(crate_dir.join("cbindgen.toml")).expect("cbindgen.toml");
    let mut text = Vec::new();
    cbindgen::Builder::new()
        .with_crate(crate_dir)
        .with_config(config)
        .generate()
        .expect("cbindgen generates the header")
        .write(&mut text);
    let text = String::from_utf8(text).expect("UTF-8 header");
    let path = crate_dir.join("include/msr_client.h");
    if std::env::var_os("MSR_REGENERATE").is_some() {
        std::fs::write(&path, &text).expect("write the header");
        return;
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == text,
        "client/include/msr_client.h is not what the code generates: regenerate it with `MSR_REGENERATE=1 cargo test -p msr-client --test header` and commit it"
    );
}
