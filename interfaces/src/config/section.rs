//! The one place a configuration field's default is written: `section!` declares a
//! section's struct with each field's default beside it, derives `Default` from those, and
//! appends "Default: `…`" to the field's doc, so docs, `Default` and `sar config defaults`
//! cannot disagree.

/// A configuration section: its own range checks, naming the field (within the section)
/// and what is wrong.
pub trait Section {
    fn validate(&self) -> Result<(), (String, String)> {
        Ok(())
    }
}

macro_rules! section {
    (
        $(#[$meta:meta])*
        pub struct $name:ident {
            $(
                $(#[doc = $doc:literal])*
                pub $field:ident : $ty:ty = $default:expr
            ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct $name {
            $(
                $(#[doc = $doc])*
                #[doc = ""]
                #[doc = concat!("Default: `", stringify!($default), "`.")]
                pub $field: $ty,
            )*
        }

        impl Default for $name {
            fn default() -> Self {
                Self { $($field: $default,)* }
            }
        }
    };
}
pub(crate) use section;

/// `Err` naming `field` unless `lo <= v <= hi` (NaN and infinities are outside).
pub fn within(field: &str, v: f64, lo: f64, hi: f64) -> Result<(), (String, String)> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err((field.into(), format!("{v} is out of range ({lo} to {hi})")))
    }
}
