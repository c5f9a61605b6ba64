//! The registry of one user's variants file on top of the built-in variants: loading it
//! validates every entry, compiling each variant's model with its edits.

use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::error::EnvError;
use crate::model::EnvModel;
use crate::variant::{Variant, VariantInfo, variant, variant_names};

/// The longest variant name a variants file may define.
pub const MAX_VARIANT_NAME: usize = 100;

/// The built-in variants plus, optionally, those of one user's variants file.
///
/// A variants file has the schema of `envs/variants.json`: `{"about": "...", "variants":
/// [{"name", "base", "edits", ...}]}` (`about`, `property`, `source`, `target` and `rationale`
/// may be left out). It is validated completely when loaded: every entry parses, every name is
/// new (no built-in name, no name a built-in family resolves, no repeats) and usable as a file
/// name, and every variant compiles with its edits.
#[derive(Clone, Debug, Default)]
pub struct Registry {
    file: Option<PathBuf>,
    user: Vec<VariantInfo>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct UserFile {
    #[serde(default)]
    #[allow(dead_code)]
    about: String,
    variants: Vec<serde_json::Value>,
}

impl Registry {
    /// The built-in variants only (what [`variant`] resolves).
    pub fn builtin() -> Registry {
        Registry::default()
    }

    /// The built-ins plus the variants of the file at `path`.
    ///
    /// # Errors
    /// [`EnvError::VariantsFile`] naming the file, the variant (by name, or by position when
    /// it has none) and the field: unreadable or malformed JSON, an unknown or missing field,
    /// a name that clashes with a built-in or repeats, or an edit that does not apply to the
    /// base model.
    pub fn with_file(path: &Path) -> Result<Registry, EnvError> {
        let file_err = |variant: Option<String>, reason: String| EnvError::VariantsFile {
            path: path.to_path_buf(),
            variant,
            reason,
        };
        let text = std::fs::read_to_string(path).map_err(|e| file_err(None, e.to_string()))?;
        let file: UserFile =
            serde_json::from_str(&text).map_err(|e| file_err(None, e.to_string()))?;
        if file.variants.is_empty() {
            return Err(file_err(None, "`variants` is empty".into()));
        }
        let mut user: Vec<VariantInfo> = Vec::with_capacity(file.variants.len());
        for (i, entry) in file.variants.into_iter().enumerate() {
            let label = match entry.get("name").and_then(|n| n.as_str()) {
                Some(n) => n.to_string(),
                None => format!("#{i} (variants[{i}])"),
            };
            let info: VariantInfo = serde_json::from_value(entry)
                .map_err(|e| file_err(Some(label.clone()), e.to_string()))?;
            check_user_name(&info.name).map_err(|r| file_err(Some(label.clone()), r))?;
            match variant(&info.name) {
                Err(EnvError::UnknownVariant { .. }) => {}
                _ => {
                    return Err(file_err(
                        Some(label),
                        "name: clashes with a built-in variant or family name (see \
                         docs/variants.md); choose another"
                            .into(),
                    ));
                }
            }
            if user.iter().any(|u| u.name == info.name) {
                return Err(file_err(
                    Some(label),
                    "name: defined twice in this file".into(),
                ));
            }
            EnvModel::new(&info.variant())
                .map_err(|e| file_err(Some(label.clone()), e.to_string()))?;
            user.push(info);
        }
        tracing::debug!(file = %path.display(), variants = user.len(), "loaded variants file");
        Ok(Registry {
            file: Some(path.to_path_buf()),
            user,
        })
    }

    /// [`Registry::with_file`] when `path` is given, else [`Registry::builtin`].
    ///
    /// # Errors
    /// As [`Registry::with_file`].
    pub fn open(path: Option<&Path>) -> Result<Registry, EnvError> {
        match path {
            Some(p) => Registry::with_file(p),
            None => Ok(Registry::builtin()),
        }
    }

    /// The variants file loaded, if any.
    pub fn file(&self) -> Option<&Path> {
        self.file.as_deref()
    }

    /// The variants of the user's file, in file order.
    pub fn user_variants(&self) -> &[VariantInfo] {
        &self.user
    }

    /// Every named variant: the built-ins, then the user's.
    pub fn names(&self) -> Vec<String> {
        variant_names()
            .into_iter()
            .map(str::to_string)
            .chain(self.user.iter().map(|u| u.name.clone()))
            .collect()
    }

    /// Look up `name`: a user variant, else as [`variant`].
    ///
    /// # Errors
    /// As [`variant`]; [`EnvError::UnknownVariant`] lists the user's names too.
    pub fn variant(&self, name: &str) -> Result<Variant, EnvError> {
        if let Some(info) = self.user.iter().find(|u| u.name == name) {
            return Ok(info.variant());
        }
        match variant(name) {
            Err(EnvError::UnknownVariant { name, .. }) => Err(EnvError::UnknownVariant {
                name,
                valid: self.names(),
            }),
            other => other,
        }
    }
}

/// Look up `name` among the built-ins and, when `file` is given, the variants of that file.
///
/// # Errors
/// As [`Registry::with_file`] and [`Registry::variant`].
pub fn variant_in(name: &str, file: Option<&Path>) -> Result<Variant, EnvError> {
    Registry::open(file)?.variant(name)
}

/// A user variant's name must be usable as a file name (datasets are named after it).
fn check_user_name(name: &str) -> Result<(), String> {
    let ok_chars = name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c));
    if name.is_empty() || name.len() > MAX_VARIANT_NAME || !ok_chars || name.starts_with(['.', '-'])
    {
        return Err(format!(
            "name {name:?}: use 1 to {MAX_VARIANT_NAME} letters, digits, '-', '_' or '.', \
             not starting with '.' or '-'"
        ));
    }
    Ok(())
}
