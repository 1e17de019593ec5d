//! The run's secret: a random 64-bit number that `cogswarm` hands the processes it starts in the
//! environment, and that an agent must show to join. One parser for every reader.

use crate::TransportError;

/// Environment variable that hands the run's secret to the processes the orchestrator starts.
pub const SECRET_ENV: &str = "COGSWARM_RUN_SECRET";

/// Environment variable that hands the world the secret of agents started by hand for the
/// robots `cogswarm` leaves to them (`--external`): the secret the user gave `cogswarm` in
/// [`SECRET_ENV`]. The agents `cogswarm` starts get a secret of their own.
pub const EXTERNAL_SECRET_ENV: &str = "COGSWARM_EXTERNAL_SECRET";

/// Parses a secret: a decimal number, not 0 (0 means "no secret" on the wire).
pub fn parse_secret(var: &'static str, text: &str) -> Result<u64, TransportError> {
    let fail = |reason: &str| TransportError::Secret {
        var,
        reason: reason.to_string(),
    };
    match text.trim().parse::<u64>() {
        Ok(0) => Err(fail("0 is not allowed")),
        Ok(secret) => Ok(secret),
        Err(e) => Err(fail(&format!("{text:?}: {e}"))),
    }
}

/// The secret in environment variable `var`: `None` when it is unset, an error when it is set to
/// anything but a valid secret (a typo never silently runs a run without one).
pub fn secret_from_env(var: &'static str) -> Result<Option<u64>, TransportError> {
    match std::env::var(var) {
        Ok(text) => parse_secret(var, &text).map(Some),
        Err(std::env::VarError::NotPresent) => Ok(None),
        Err(std::env::VarError::NotUnicode(_)) => Err(TransportError::Secret {
            var,
            reason: "not valid UTF-8".into(),
        }),
    }
}

/// A fresh secret for a run (never 0).
pub fn fresh_secret() -> u64 {
    let mut bytes = [0u8; 8];
    // getrandom(2) from the kernel; falls back to the clock only if it fails.
    // SAFETY: the buffer is 8 writable bytes.
    let got = unsafe { libc::getrandom(bytes.as_mut_ptr().cast(), bytes.len(), 0) };
    let secret = if got == 8 {
        u64::from_ne_bytes(bytes)
    } else {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_nanos() as u64)
            .unwrap_or(0);
        nanos ^ (u64::from(std::process::id()) << 32)
    };
    secret | 1
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn secrets_parse_or_fail_naming_the_variable() {
        assert_eq!(parse_secret(SECRET_ENV, "42").unwrap(), 42);
        assert_eq!(parse_secret(SECRET_ENV, " 7\n").unwrap(), 7);
        for bad in ["", "0", "-1", "x", "18446744073709551616"] {
            let e = parse_secret(SECRET_ENV, bad).unwrap_err().to_string();
            assert!(e.contains(SECRET_ENV), "{bad:?}: {e}");
        }
        assert_ne!(fresh_secret(), 0);
    }
}
