//! docs/formats.md carries the data-set contract in the repository; it must
//! stay the same text as ../shared/formats.md, which every reader and
//! writer follows (CI has ../shared beside the checkout).

#[test]
fn docs_formats_md_mirrors_the_shared_contract() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let doc = std::fs::read_to_string(root.join("docs/formats.md")).expect("docs/formats.md");
    let shared = std::fs::read_to_string(root.join("../shared/formats.md")).expect("../shared/formats.md beside the checkout");
    let (_, body) = doc.split_once("\n\n").expect("the mirror note, a blank line, then the contract");
    let contract = body.split("\n## What jointfree writes beyond the minimum\n").next().expect("split");
    assert!(contract == shared, "docs/formats.md's contract differs from ../shared/formats.md: copy it again");
}
