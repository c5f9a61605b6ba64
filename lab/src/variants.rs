//! Dynamics variants a grid or a training run may name beyond the built-ins: a user's variants
//! file (`envs/variants.json`'s schema, docs/variants.md).

use std::path::Path;

use offdyn_envs::{Registry, Variant};

use crate::error::{Result, bail};

/// The variant `name` among the built-ins and the variants of `registry`'s file, checked to be
/// trainable: its name must start with its base env's name (`hopper-...`), since the trainers
/// find the env's family (its horizon and network shape, its datasets' metadata) by that
/// prefix.
///
/// # Errors
/// An unknown name (listing the known ones), or a user variant whose name does not start with
/// its base env's name (naming the file, the variant and the field `name`).
pub fn trainable(registry: &Registry, name: &str) -> Result<Variant> {
    let v = registry.variant(name)?;
    let base = v.kind.name();
    if !name.starts_with(base) {
        bail!(
            "variants file {}: variant {name:?}: name: must start with its base env `{base}` \
             to be trained (the trainers find the env by that prefix)",
            registry
                .file()
                .map_or_else(|| "-".into(), |f| f.display().to_string())
        );
    }
    Ok(v)
}

/// [`trainable`] with the variants of the file at `path` (validated in full first).
///
/// # Errors
/// As [`Registry::with_file`] (naming the file, the variant and the field) and [`trainable`].
pub fn trainable_in(name: &str, path: &Path) -> Result<Variant> {
    trainable(&Registry::with_file(path)?, name)
}
