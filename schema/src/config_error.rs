//! One error type for a config or input value that is refused, shared by the
//! generator (`dataset-gen`'s generation configs) and the trainer (training
//! configs, search spaces, options checked against a dataset).
//!
//! It names the field, the value found and what is allowed, as
//!
//! ```text
//! `fps` = 30 is out of range (allowed: a divisor of 100: 1, 2, 4, 5, 10, 20, 25, 50 or 100)
//! ```
//!
//! and not the file: the caller that read the value adds where it came from in
//! front (`bad.toml: …`, `--config bad.toml: …`).

/// A config or input value outside what is accepted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("`{field}` = {value} is out of range (allowed: {allowed})")]
pub struct ConfigError {
    /// The field, e.g. `trial.cartesian_speed`, `inner_lr` or
    /// `policy.channels[2]` (or an option, e.g. `--trials`).
    pub field: String,
    /// The value found, as written in the message.
    pub value: String,
    /// What is allowed instead, e.g. `1 ..= 64` (a range, the choices, or the
    /// bound that fits with the other values kept, and why).
    pub allowed: String,
}

impl ConfigError {
    /// A refusal of `field` = `value`, with what is `allowed` in words.
    pub fn new(field: impl Into<String>, value: impl std::fmt::Display, allowed: impl Into<String>) -> Self {
        Self { field: field.into(), value: value.to_string(), allowed: allowed.into() }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_message_names_field_value_and_what_is_allowed() {
        let e = ConfigError::new("position_weight", -0.5, "0 ..= 100");
        assert_eq!((e.field.as_str(), e.value.as_str(), e.allowed.as_str()), ("position_weight", "-0.5", "0 ..= 100"));
        assert_eq!(e.to_string(), "`position_weight` = -0.5 is out of range (allowed: 0 ..= 100)");
    }
}
