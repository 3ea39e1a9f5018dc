//! `cargo xtask api [--bless]`: the public API of `hippo-rl` as one sorted text file, compared with
//! the committed `docs/api/hippo-rl.txt`, so that a change to what users can name (an item, a field,
//! a signature, a trait impl, `#[non_exhaustive]`) is a decision recorded in a diff, not an accident.
//!
//! The listing comes from rustdoc's JSON output (an unstable rustdoc format, enabled on the stable
//! toolchain with `RUSTC_BOOTSTRAP=1`, in its own target folder so the main build is untouched). Each
//! line is one public item, field, variant, method or impl with its full path and signature;
//! blanket impls are left out.

use serde_json::Value;
use std::collections::BTreeSet;
use std::fmt::Write as _;
use std::path::Path;

use crate::{Result, cargo};

/// The committed listing, relative to the repository root.
pub const SNAPSHOT: &str = "docs/api/hippo-rl.txt";

/// Builds the listing and compares it with the snapshot (`bless`: rewrites the snapshot instead).
pub fn run(root: &Path, bless: bool) -> Result<()> {
    let listing = listing(root)?;
    let path = root.join(SNAPSHOT);
    if bless {
        std::fs::create_dir_all(path.parent().expect("the snapshot has a folder"))
            .map_err(|e| format!("cannot create the folder of {SNAPSHOT}: {e}"))?;
        std::fs::write(&path, &listing).map_err(|e| format!("cannot write {SNAPSHOT}: {e}"))?;
        println!("xtask: wrote {SNAPSHOT} ({} lines)", listing.lines().count());
        return Ok(());
    }
    let old = std::fs::read_to_string(&path).map_err(|e| format!("cannot read {SNAPSHOT}: {e}"))?;
    let diff = line_diff(&old, &listing);
    if diff.is_empty() {
        println!("xtask: the public API matches {SNAPSHOT} ({} lines)", listing.lines().count());
        return Ok(());
    }
    Err(format!(
        "the public API differs from {SNAPSHOT} (- committed, + now):\n{diff}\nIf the change is \
         intended, run `cargo xtask api --bless`, commit the file, and say in CHANGELOG.md what a user \
         notices (a removed or changed line breaks someone's code)."
    ))
}

/// The lines only in `old` (`-`) and only in `new` (`+`), in order.
fn line_diff(old: &str, new: &str) -> String {
    let (a, b): (BTreeSet<&str>, BTreeSet<&str>) = (old.lines().collect(), new.lines().collect());
    let mut out = String::new();
    for l in a.difference(&b) {
        let _ = writeln!(out, "- {l}");
    }
    for l in b.difference(&a) {
        let _ = writeln!(out, "+ {l}");
    }
    out
}

fn listing(root: &Path) -> Result<String> {
    let target = root.join("target/api");
    println!("xtask: rustdoc JSON of hippo-rl (all features) into target/api");
    let status = cargo()
        .current_dir(root)
        .env("RUSTC_BOOTSTRAP", "1")
        .args(["rustdoc", "--lib", "-p", "hippo-rl", "--all-features", "--target-dir"])
        .arg(&target)
        .args(["--", "-Z", "unstable-options", "--output-format", "json", "--cap-lints", "allow"])
        .status()
        .map_err(|e| format!("cannot run cargo: {e}"))?;
    if !status.success() {
        return Err("cargo rustdoc failed".into());
    }
    let file = target.join("doc/hippo_rl.json");
    let text = std::fs::read_to_string(&file).map_err(|e| format!("cannot read {}: {e}", file.display()))?;
    let doc: Value = serde_json::from_str(&text).map_err(|e| format!("{}: {e}", file.display()))?;
    render_crate(&doc)
}

/// Every public item of the local crate, one line each, sorted.
pub fn render_crate(doc: &Value) -> Result<String> {
    let r = Renderer { index: &doc["index"], paths: &doc["paths"] };
    let paths = doc["paths"].as_object().ok_or("rustdoc JSON without `paths`")?;
    let mut lines = BTreeSet::new();
    for (id, p) in paths {
        if p["crate_id"].as_u64() != Some(0) {
            continue;
        }
        let Some(item) = r.index.get(id) else { continue };
        r.item(&r.full_path(p), item, &mut lines);
    }
    let mut out = String::from("# hippo-rl public API, written by `cargo xtask api --bless`; do not edit\n");
    for l in lines {
        out.push_str(&l);
        out.push('\n');
    }
    Ok(out)
}

struct Renderer<'a> {
    index: &'a Value,
    paths: &'a Value,
}

fn non_exhaustive(item: &Value) -> &'static str {
    let marked = item["attrs"].as_array().is_some_and(|a| a.iter().any(|x| x.to_string().contains("non_exhaustive")));
    if marked { " #[non_exhaustive]" } else { "" }
}

impl Renderer<'_> {
    fn full_path(&self, p: &Value) -> String {
        p["path"]
            .as_array()
            .map(|s| s.iter().filter_map(Value::as_str).collect::<Vec<_>>().join("::"))
            .unwrap_or_default()
    }

    fn by_id(&self, id: &Value) -> Option<&Value> {
        self.index.get(id.to_string())
    }

    fn item(&self, path: &str, item: &Value, out: &mut BTreeSet<String>) {
        let inner = &item["inner"];
        let ne = non_exhaustive(item);
        if let Some(s) = inner.get("struct") {
            out.insert(format!("struct {path}{}{ne}", self.generics(&s["generics"])));
            let kind = &s["kind"];
            if let Some(p) = kind.get("plain") {
                for f in p["fields"].as_array().into_iter().flatten().filter_map(|id| self.by_id(id)) {
                    out.insert(format!(
                        "field {path}.{}: {}",
                        f["name"].as_str().unwrap_or("?"),
                        self.ty(&f["inner"]["struct_field"])
                    ));
                }
                if p["has_stripped_fields"].as_bool() == Some(true) {
                    out.insert(format!("struct {path} has private fields"));
                }
            } else if let Some(t) = kind.get("tuple") {
                let fields: Vec<String> = t
                    .as_array()
                    .into_iter()
                    .flatten()
                    .map(|id| self.by_id(id).map_or("_".into(), |f| self.ty(&f["inner"]["struct_field"])))
                    .collect();
                out.insert(format!("tuple struct {path}({})", fields.join(", ")));
            }
            self.impls(path, &s["impls"], out);
        } else if let Some(e) = inner.get("enum") {
            out.insert(format!("enum {path}{}{ne}", self.generics(&e["generics"])));
            for v in e["variants"].as_array().into_iter().flatten().filter_map(|id| self.by_id(id)) {
                let name = v["name"].as_str().unwrap_or("?");
                let vne = non_exhaustive(v);
                let kind = &v["inner"]["variant"]["kind"];
                let shape = if let Some(t) = kind.get("tuple") {
                    let f: Vec<String> = t
                        .as_array()
                        .into_iter()
                        .flatten()
                        .map(|id| self.by_id(id).map_or("_".into(), |f| self.ty(&f["inner"]["struct_field"])))
                        .collect();
                    format!("({})", f.join(", "))
                } else if let Some(s) = kind.get("struct") {
                    let f: Vec<String> = s["fields"]
                        .as_array()
                        .into_iter()
                        .flatten()
                        .filter_map(|id| self.by_id(id))
                        .map(|f| {
                            format!("{}: {}", f["name"].as_str().unwrap_or("?"), self.ty(&f["inner"]["struct_field"]))
                        })
                        .collect();
                    format!(" {{ {} }}", f.join(", "))
                } else {
                    String::new()
                };
                out.insert(format!("variant {path}::{name}{shape}{vne}"));
            }
            self.impls(path, &e["impls"], out);
        } else if let Some(t) = inner.get("trait") {
            out.insert(format!("trait {path}{}{}", self.generics(&t["generics"]), self.bounds_suffix(&t["bounds"])));
            for it in t["items"].as_array().into_iter().flatten().filter_map(|id| self.by_id(id)) {
                let name = it["name"].as_str().unwrap_or("?");
                if let Some(f) = it["inner"].get("function") {
                    let provided = if f["has_body"].as_bool() == Some(true) { " (provided)" } else { "" };
                    out.insert(format!("trait fn {path}::{name}{}{provided}", self.sig(f)));
                } else if let Some(a) = it["inner"].get("assoc_type") {
                    out.insert(format!("trait type {path}::{name}{}", self.bounds_suffix(&a["bounds"])));
                } else if let Some(c) = it["inner"].get("assoc_const") {
                    out.insert(format!("trait const {path}::{name}: {}", self.ty(&c["type"])));
                }
            }
            // impls of this trait, also for types of other crates (the same line as under the type)
            for id in t["implementations"].as_array().into_iter().flatten() {
                if let Some(imp) = self.by_id(id).and_then(|i| i["inner"].get("impl"))
                    && imp["blanket_impl"].is_null()
                {
                    out.insert(self.trait_impl(imp));
                }
            }
        } else if let Some(f) = inner.get("function") {
            out.insert(format!("fn {path}{}", self.sig(f)));
        } else if let Some(t) = inner.get("type_alias") {
            out.insert(format!("type {path}{} = {}", self.generics(&t["generics"]), self.ty(&t["type"])));
        } else if let Some(c) = inner.get("constant") {
            out.insert(format!("const {path}: {}", self.ty(&c["type"])));
        } else if let Some(s) = inner.get("static") {
            out.insert(format!("static {path}: {}", self.ty(&s["type"])));
        } else if inner.get("macro").is_some() {
            out.insert(format!("macro {path}!"));
        }
    }

    fn impls(&self, path: &str, impls: &Value, out: &mut BTreeSet<String>) {
        for imp in impls.as_array().into_iter().flatten().filter_map(|id| self.by_id(id)) {
            let Some(i) = imp["inner"].get("impl") else { continue };
            if !i["blanket_impl"].is_null() {
                continue;
            }
            if !i["trait"].is_null() {
                out.insert(self.trait_impl(i));
                continue;
            }
            for it in i["items"].as_array().into_iter().flatten().filter_map(|id| self.by_id(id)) {
                if it["visibility"].as_str() != Some("public") {
                    continue;
                }
                let name = it["name"].as_str().unwrap_or("?");
                if let Some(f) = it["inner"].get("function") {
                    out.insert(format!("fn {path}::{name}{}", self.sig(f)));
                } else if let Some(c) = it["inner"].get("assoc_const") {
                    out.insert(format!("const {path}::{name}: {}", self.ty(&c["type"])));
                }
            }
        }
    }

    /// `impl<generics> Trait for Type where ...`.
    fn trait_impl(&self, i: &Value) -> String {
        let neg = if i["is_negative"].as_bool() == Some(true) { "!" } else { "" };
        format!(
            "impl{} {neg}{} for {}{}",
            self.generics(&i["generics"]),
            self.path(&i["trait"]),
            self.ty(&i["for"]),
            self.where_clause(&i["generics"])
        )
    }

    /// `<generics>(args) -> output where ...`, with the header's `const`/`unsafe`/`async`.
    fn sig(&self, f: &Value) -> String {
        let h = &f["header"];
        let mut pre = String::new();
        for (k, w) in [("is_const", "const "), ("is_async", "async "), ("is_unsafe", "unsafe ")] {
            if h[k].as_bool() == Some(true) {
                pre.push_str(w);
            }
        }
        let s = &f["sig"];
        let args: Vec<String> = s["inputs"]
            .as_array()
            .into_iter()
            .flatten()
            .map(|a| format!("{}: {}", a[0].as_str().unwrap_or("_"), self.ty(&a[1])))
            .collect();
        let out = if s["output"].is_null() { String::new() } else { format!(" -> {}", self.ty(&s["output"])) };
        let pre = if pre.is_empty() { String::new() } else { format!(" [{}]", pre.trim_end()) };
        format!("{}({}){out}{}{pre}", self.generics(&f["generics"]), args.join(", "), self.where_clause(&f["generics"]))
    }

    fn generics(&self, g: &Value) -> String {
        let params: Vec<String> = g["params"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|p| {
                let name = p["name"].as_str().unwrap_or("?");
                let k = &p["kind"];
                if let Some(t) = k.get("type") {
                    if t["is_synthetic"].as_bool() == Some(true) {
                        return None; // `impl Trait` arguments show in the argument
                    }
                    let d =
                        if t["default"].is_null() { String::new() } else { format!(" = {}", self.ty(&t["default"])) };
                    Some(format!("{name}{}{d}", self.bounds_suffix(&t["bounds"])))
                } else if k.get("lifetime").is_some() {
                    Some(name.to_string())
                } else if let Some(c) = k.get("const") {
                    Some(format!("const {name}: {}", self.ty(&c["type"])))
                } else {
                    Some(name.to_string())
                }
            })
            .collect();
        if params.is_empty() { String::new() } else { format!("<{}>", params.join(", ")) }
    }

    fn where_clause(&self, g: &Value) -> String {
        let preds: Vec<String> = g["where_predicates"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|w| {
                w.get("bound_predicate")
                    .map(|b| format!("{}{}", self.ty(&b["type"]), self.bounds_suffix(&b["bounds"])))
                    .or_else(|| w.get("eq_predicate").map(|e| format!("{} = {}", self.ty(&e["lhs"]), e["rhs"])))
            })
            .collect();
        if preds.is_empty() { String::new() } else { format!(" where {}", preds.join(", ")) }
    }

    fn bounds_suffix(&self, b: &Value) -> String {
        let s = self.bounds(b);
        if s.is_empty() { s } else { format!(": {s}") }
    }

    fn bounds(&self, b: &Value) -> String {
        b.as_array()
            .into_iter()
            .flatten()
            .map(|x| {
                if let Some(t) = x.get("trait_bound") {
                    let m = match t["modifier"].as_str() {
                        Some("maybe") => "?",
                        Some("maybe_const") => "~const ",
                        _ => "",
                    };
                    format!("{m}{}", self.path(&t["trait"]))
                } else if let Some(l) = x.get("outlives") {
                    l.as_str().unwrap_or("'?").to_string()
                } else if let Some(u) = x.get("use") {
                    let names: Vec<String> = u
                        .as_array()
                        .into_iter()
                        .flatten()
                        .map(|n| n.as_str().map_or_else(|| n.to_string(), str::to_string))
                        .collect();
                    format!("use<{}>", names.join(", "))
                } else {
                    x.to_string()
                }
            })
            .collect::<Vec<_>>()
            .join(" + ")
    }

    /// A path with its generic arguments, named by its full path where rustdoc knows it.
    fn path(&self, p: &Value) -> String {
        let name = self
            .paths
            .get(p["id"].to_string())
            .map(|q| self.full_path(q))
            .filter(|s| !s.is_empty())
            .unwrap_or_else(|| p["path"].as_str().unwrap_or("?").to_string());
        format!("{name}{}", self.args(&p["args"]))
    }

    fn args(&self, a: &Value) -> String {
        if let Some(ab) = a.get("angle_bracketed") {
            let mut parts: Vec<String> = ab["args"]
                .as_array()
                .into_iter()
                .flatten()
                .map(|x| {
                    if let Some(t) = x.get("type") {
                        self.ty(t)
                    } else if let Some(l) = x.get("lifetime") {
                        l.as_str().unwrap_or("'?").to_string()
                    } else if let Some(c) = x.get("const") {
                        c["expr"].as_str().unwrap_or("?").to_string()
                    } else {
                        "_".to_string()
                    }
                })
                .collect();
            for c in ab["constraints"].as_array().into_iter().flatten() {
                let name = c["name"].as_str().unwrap_or("?");
                let b = &c["binding"];
                if let Some(e) = b.get("equality") {
                    let rhs = e.get("type").map_or_else(|| e.to_string(), |t| self.ty(t));
                    parts.push(format!("{name} = {rhs}"));
                } else if let Some(bs) = b.get("constraint") {
                    parts.push(format!("{name}: {}", self.bounds(bs)));
                }
            }
            if parts.is_empty() { String::new() } else { format!("<{}>", parts.join(", ")) }
        } else if let Some(p) = a.get("parenthesized") {
            let ins: Vec<String> = p["inputs"].as_array().into_iter().flatten().map(|t| self.ty(t)).collect();
            let out = if p["output"].is_null() { String::new() } else { format!(" -> {}", self.ty(&p["output"])) };
            format!("({}){out}", ins.join(", "))
        } else {
            String::new()
        }
    }

    fn ty(&self, t: &Value) -> String {
        if let Some(p) = t.get("resolved_path") {
            self.path(p)
        } else if let Some(g) = t.get("generic") {
            g.as_str().unwrap_or("?").to_string()
        } else if let Some(p) = t.get("primitive") {
            p.as_str().unwrap_or("?").to_string()
        } else if let Some(r) = t.get("borrowed_ref") {
            let l = r["lifetime"].as_str().map(|l| format!("{l} ")).unwrap_or_default();
            let m = if r["is_mutable"].as_bool() == Some(true) { "mut " } else { "" };
            format!("&{l}{m}{}", self.ty(&r["type"]))
        } else if let Some(s) = t.get("slice") {
            format!("[{}]", self.ty(s))
        } else if let Some(a) = t.get("array") {
            format!("[{}; {}]", self.ty(&a["type"]), a["len"].as_str().unwrap_or("?"))
        } else if let Some(tu) = t.get("tuple") {
            let parts: Vec<String> = tu.as_array().into_iter().flatten().map(|x| self.ty(x)).collect();
            format!("({})", parts.join(", "))
        } else if let Some(b) = t.get("impl_trait") {
            format!("impl {}", self.bounds(b))
        } else if let Some(d) = t.get("dyn_trait") {
            let mut parts: Vec<String> =
                d["traits"].as_array().into_iter().flatten().map(|x| self.path(&x["trait"])).collect();
            if let Some(l) = d["lifetime"].as_str() {
                parts.push(l.to_string());
            }
            format!("dyn {}", parts.join(" + "))
        } else if let Some(q) = t.get("qualified_path") {
            let tr = if q["trait"].is_null() { String::new() } else { format!(" as {}", self.path(&q["trait"])) };
            format!("<{}{tr}>::{}", self.ty(&q["self_type"]), q["name"].as_str().unwrap_or("?"))
        } else if let Some(p) = t.get("raw_pointer") {
            let m = if p["is_mutable"].as_bool() == Some(true) { "mut" } else { "const" };
            format!("*{m} {}", self.ty(&p["type"]))
        } else if let Some(f) = t.get("function_pointer") {
            let args: Vec<String> =
                f["sig"]["inputs"].as_array().into_iter().flatten().map(|a| self.ty(&a[1])).collect();
            let out = if f["sig"]["output"].is_null() {
                String::new()
            } else {
                format!(" -> {}", self.ty(&f["sig"]["output"]))
            };
            format!("fn({}){out}", args.join(", "))
        } else if t.as_str() == Some("infer") {
            "_".to_string()
        } else {
            t.to_string()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A two-item crate in rustdoc's JSON shape: a `#[non_exhaustive]` struct with a public field
    /// and a method, and a free function.
    fn doc(non_exhaustive: bool, field_ty: &str) -> Value {
        let attrs: Vec<&str> = if non_exhaustive { vec!["non_exhaustive"] } else { vec![] };
        serde_json::json!({
            "paths": {
                "1": {"crate_id": 0, "path": ["c", "S"], "kind": "struct"},
                "4": {"crate_id": 0, "path": ["c", "f"], "kind": "function"},
                "9": {"crate_id": 1, "path": ["core", "option", "Option"], "kind": "enum"}
            },
            "index": {
                "1": {"name": "S", "attrs": attrs, "inner": {"struct": {
                    "kind": {"plain": {"fields": [2], "has_stripped_fields": false}},
                    "generics": {"params": [], "where_predicates": []}, "impls": [3]}}},
                "2": {"name": "x", "inner": {"struct_field": {"primitive": field_ty}}},
                "3": {"inner": {"impl": {"trait": null, "blanket_impl": null, "for": {"resolved_path": {"path": "S", "id": 1, "args": null}},
                    "generics": {"params": [], "where_predicates": []}, "items": [5]}}},
                "5": {"name": "new", "visibility": "public", "inner": {"function": {
                    "sig": {"inputs": [], "output": {"generic": "Self"}},
                    "generics": {"params": [], "where_predicates": []}, "header": {}}}},
                "4": {"name": "f", "inner": {"function": {
                    "sig": {"inputs": [["a", {"borrowed_ref": {"lifetime": null, "is_mutable": true, "type": {"slice": {"primitive": "f64"}}}}]],
                        "output": {"resolved_path": {"path": "Option", "id": 9, "args": {"angle_bracketed": {"args": [{"type": {"primitive": "usize"}}], "constraints": []}}}}},
                    "generics": {"params": [], "where_predicates": []}, "header": {"is_const": true}}}}
            }
        })
    }

    #[test]
    fn items_fields_methods_and_signatures_are_listed() {
        let text = render_crate(&doc(true, "f64")).unwrap();
        let lines: Vec<&str> = text.lines().skip(1).collect();
        assert_eq!(
            lines,
            [
                "field c::S.x: f64",
                "fn c::S::new() -> Self",
                "fn c::f(a: &mut [f64]) -> core::option::Option<usize> [const]",
                "struct c::S #[non_exhaustive]",
            ]
        );
    }

    #[test]
    fn a_changed_field_or_attribute_shows_in_the_diff() {
        let old = render_crate(&doc(true, "f64")).unwrap();
        assert_eq!(line_diff(&old, &old), "");
        let d = line_diff(&old, &render_crate(&doc(false, "f32")).unwrap());
        assert!(d.contains("- struct c::S #[non_exhaustive]\n") && d.contains("+ struct c::S\n"), "{d}");
        assert!(d.contains("- field c::S.x: f64\n") && d.contains("+ field c::S.x: f32\n"), "{d}");
    }
}
