//! What every Zenoh session of a run's agent hosts shares ([`crate::hosts`]): the endpoints and
//! their checks ([`RemoteEndpoints`]: a `tcp/` endpoint on loopback only, any other `tls/` with a
//! CA, a certificate and a key, [`TlsFiles`], for mutual TLS), the Zenoh configuration (peer or
//! client, multicast and gossip scouting off, the lease, no shared memory), and the seal every
//! frame both ways ends in ([`LinkKey`]: [`SEAL_LEN`] bytes of HMAC-SHA-256 keyed by the run's id
//! and secret, over the direction, the frame's subject and its bytes). The secret itself is never
//! sent, not even inside TLS: a join proves it by its seal.

use crate::TransportError;
use hmac::{Hmac, Mac};
use sha2::{Digest, Sha256};
use std::path::PathBuf;
use std::time::Duration;

/// The Zenoh lease of a remote link by default (ms): a host that drops off the network is seen
/// gone within it.
pub const DEFAULT_LEASE_MS: u64 = 3000;

/// The certificates of a TLS endpoint: the CA that signed every party's certificate, and this
/// party's certificate and private key (PEM files).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TlsFiles {
    pub ca: PathBuf,
    pub certificate: PathBuf,
    pub key: PathBuf,
}

impl TlsFiles {
    /// The TLS files of the `--tls-ca`, `--tls-cert` and `--tls-key` flags: all three or none.
    pub fn from_flags(
        ca: Option<PathBuf>,
        certificate: Option<PathBuf>,
        key: Option<PathBuf>,
    ) -> Result<Option<TlsFiles>, TransportError> {
        match (ca, certificate, key) {
            (None, None, None) => Ok(None),
            (Some(ca), Some(certificate), Some(key)) => Ok(Some(TlsFiles {
                ca,
                certificate,
                key,
            })),
            _ => Err(TransportError::Protocol(
                "TLS needs all of --tls-ca, --tls-cert and --tls-key".into(),
            )),
        }
    }
}

/// Where and how a remote link talks: the endpoints (the world listens on them, an agent
/// connects to them), TLS, and the lease.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RemoteEndpoints {
    /// Zenoh locators, `tcp/HOST:PORT` (loopback only) or `tls/HOST:PORT`.
    pub endpoints: Vec<String>,
    pub tls: Option<TlsFiles>,
    /// The Zenoh lease (ms).
    pub lease_ms: u64,
}

impl RemoteEndpoints {
    /// The command-line flags that hand these endpoints to a child process (`cogswarm world`
    /// given `--listen`): each endpoint after `endpoint_flag`, the TLS files and the lease, as
    /// the flags of [`crate::remote`]'s users read them back.
    pub fn child_flags(&self, endpoint_flag: &str) -> Vec<String> {
        let mut args = Vec::new();
        for e in &self.endpoints {
            args.extend([endpoint_flag.to_string(), e.clone()]);
        }
        if let Some(tls) = &self.tls {
            for (flag, path) in [
                ("--tls-ca", &tls.ca),
                ("--tls-cert", &tls.certificate),
                ("--tls-key", &tls.key),
            ] {
                args.extend([flag.to_string(), path.display().to_string()]);
            }
        }
        args.extend(["--lease-ms".to_string(), self.lease_ms.to_string()]);
        args
    }

    pub fn new(endpoints: Vec<String>, tls: Option<TlsFiles>) -> RemoteEndpoints {
        RemoteEndpoints {
            endpoints,
            tls,
            lease_ms: DEFAULT_LEASE_MS,
        }
    }

    /// Checks the endpoints: well formed, `tcp/` on loopback only, `tls/` with its certificates
    /// (readable files). The error names the endpoint or file and says what to do.
    pub fn check(&self) -> Result<(), TransportError> {
        let bad = |reason: String| TransportError::Protocol(reason);
        if self.endpoints.is_empty() {
            return Err(bad("no Zenoh endpoint given".into()));
        }
        if !(100..=600_000).contains(&self.lease_ms) {
            return Err(bad(format!(
                "a Zenoh lease of {} ms: it must lie in 100..=600000",
                self.lease_ms
            )));
        }
        for e in &self.endpoints {
            let Some((scheme, address)) = e.split_once('/') else {
                return Err(bad(format!(
                    "endpoint {e:?} is not of the form PROTO/HOST:PORT (tls/10.0.0.1:7447)"
                )));
            };
            let host = address.rsplit_once(':').map(|(h, _)| h).unwrap_or("");
            if host.is_empty() || e.contains(['"', '\\', '#', '?']) {
                return Err(bad(format!(
                    "endpoint {e:?} is not of the form PROTO/HOST:PORT (tls/10.0.0.1:7447)"
                )));
            }
            match scheme {
                "tcp" if is_loopback(host) => {}
                "tcp" => {
                    return Err(bad(format!(
                        "endpoint {e:?}: plain tcp/ is for loopback only (nothing crosses a \
                         network in clear): use tls/{address} with --tls-ca, --tls-cert and \
                         --tls-key"
                    )))
                }
                "tls" if self.tls.is_none() => {
                    return Err(bad(format!(
                        "endpoint {e:?} needs its certificates: --tls-ca, --tls-cert and --tls-key"
                    )))
                }
                "tls" => {}
                other => {
                    return Err(bad(format!(
                        "endpoint {e:?}: protocol {other:?} is not served (tcp/ on loopback, or \
                         tls/)"
                    )))
                }
            }
        }
        if let Some(tls) = &self.tls {
            for (what, path) in [
                ("--tls-ca", &tls.ca),
                ("--tls-cert", &tls.certificate),
                ("--tls-key", &tls.key),
            ] {
                std::fs::File::open(path)
                    .map_err(|e| bad(format!("{what} {}: cannot be read: {e}", path.display())))?;
            }
        }
        Ok(())
    }

    /// The Zenoh configuration: listening (the world) or connecting as a client (an agent,
    /// which gives up after `connect_timeout`), multicast scouting off, the lease, and mutual
    /// TLS when certificates are given.
    pub fn config(
        &self,
        listen: bool,
        connect_timeout: Duration,
    ) -> Result<zenoh::Config, TransportError> {
        self.check()?;
        let mut c = zenoh::Config::default();
        let set = |c: &mut zenoh::Config, key: &str, value: String| {
            c.insert_json5(key, &value)
                .map_err(|e| TransportError::Protocol(format!("zenoh config {key} = {value}: {e}")))
        };
        set(
            &mut c,
            "mode",
            if listen { "\"peer\"" } else { "\"client\"" }.into(),
        )?;
        set(&mut c, "scouting/multicast/enabled", "false".into())?;
        set(&mut c, "scouting/gossip/enabled", "false".into())?;
        // No shared memory between the world and a host: they share none (and Zenoh's segments
        // would be left in /dev/shm, also on a clean exit, when a build turns the feature on).
        set(&mut c, "transport/shared_memory/enabled", "false".into())?;
        let endpoints = format!("{:?}", self.endpoints);
        if listen {
            set(&mut c, "listen/endpoints", endpoints)?;
            set(&mut c, "connect/endpoints", "[]".into())?;
        } else {
            set(&mut c, "connect/endpoints", endpoints)?;
            set(&mut c, "listen/endpoints", "[]".into())?;
            // Retry until the connect timeout (the world may not listen yet), then fail: a
            // handshake that never succeeds (a certificate the world's CA did not sign) ends
            // in an error, not a wait without end.
            set(
                &mut c,
                "connect/timeout_ms",
                connect_timeout.as_millis().max(1).to_string(),
            )?;
            set(&mut c, "connect/exit_on_failure", "true".into())?;
            // Zenoh tries again after 1 s by default: a relay started with its world (a
            // launcher, a test, the bench) would lose that second on every run.
            set(
                &mut c,
                "connect/retry",
                "{period_init_ms: 50, period_max_ms: 1000, period_increase_factor: 2}".into(),
            )?;
        }
        set(&mut c, "transport/link/tx/lease", self.lease_ms.to_string())?;
        set(&mut c, "transport/link/tx/keep_alive", "4".into())?;
        if let Some(tls) = &self.tls {
            let path = |p: &PathBuf| format!("{:?}", p.display().to_string());
            set(
                &mut c,
                "transport/link/tls/root_ca_certificate",
                path(&tls.ca),
            )?;
            set(&mut c, "transport/link/tls/enable_mtls", "true".into())?;
            let (key, certificate) = if listen {
                ("listen_private_key", "listen_certificate")
            } else {
                ("connect_private_key", "connect_certificate")
            };
            set(&mut c, &format!("transport/link/tls/{key}"), path(&tls.key))?;
            set(
                &mut c,
                &format!("transport/link/tls/{certificate}"),
                path(&tls.certificate),
            )?;
        }
        Ok(c)
    }
}

/// The length of a message's seal (bytes of HMAC-SHA-256).
pub const SEAL_LEN: usize = 16;
pub(crate) const TO_WORLD: u8 = b'u';
pub(crate) const TO_AGENT: u8 = b'd';

/// The key that seals the messages of one run's remote link: derived from the run id and the
/// run's secret (`COGSWARM_RUN_SECRET`), known to the world and to the remote agents, never
/// sent.
#[derive(Clone)]
pub struct LinkKey(Hmac<Sha256>);

impl LinkKey {
    pub fn new(run_id: &str, secret: u64) -> LinkKey {
        let mut derived = Sha256::new();
        derived.update(b"cogswarm remote link v1\0");
        derived.update(run_id.as_bytes());
        derived.update([0]);
        derived.update(secret.to_le_bytes());
        // HMAC takes a key of any length: this cannot fail.
        LinkKey(
            Hmac::new_from_slice(&derived.finalize()).expect("HMAC-SHA-256 takes a 32-byte key"),
        )
    }

    fn mac(&self, direction: u8, subject: &[u8], bytes: &[u8]) -> Hmac<Sha256> {
        let mut mac = self.0.clone();
        mac.update(&[direction]);
        mac.update(subject);
        mac.update(bytes);
        mac
    }

    /// A 32-byte key of this run for `label`, `subject` and `bytes` (the salt of a host's
    /// frame keys, [`crate::hostauth`]): only holders of the run's secret can make it.
    pub(crate) fn derive(&self, label: &[u8], subject: &[u8], bytes: &[u8]) -> [u8; 32] {
        let mut mac = self.0.clone();
        mac.update(b"derive\0");
        mac.update(label);
        mac.update(&[0]);
        mac.update(subject);
        mac.update(bytes);
        mac.finalize().into_bytes().into()
    }

    /// Appends the seal of `out` (sent towards `direction`, about `subject`: a robot's id, or
    /// an agent host's name) to it.
    pub(crate) fn seal_for(&self, direction: u8, subject: &[u8], out: &mut Vec<u8>) {
        let tag = self.mac(direction, subject, out).finalize().into_bytes();
        out.extend_from_slice(&tag[..SEAL_LEN]);
    }

    /// The bytes of a sealed message about `subject` without their seal, if the seal verifies
    /// (compared in constant time).
    pub(crate) fn open_for<'a>(
        &self,
        direction: u8,
        subject: &[u8],
        sealed: &'a [u8],
    ) -> Option<&'a [u8]> {
        let cut = sealed.len().checked_sub(SEAL_LEN)?;
        let (bytes, tag) = sealed.split_at(cut);
        self.mac(direction, subject, bytes)
            .verify_truncated_left(tag)
            .ok()
            .map(|()| bytes)
    }
}

fn is_loopback(host: &str) -> bool {
    let host = host.trim_start_matches('[').trim_end_matches(']');
    host == "localhost"
        || host
            .parse::<std::net::IpAddr>()
            .is_ok_and(|ip| ip.is_loopback())
}

pub(crate) fn zerr(what: &str) -> impl Fn(zenoh::Error) -> TransportError + '_ {
    move |e| TransportError::Protocol(format!("zenoh: {what}: {e}"))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn endpoints(list: &[&str], tls: bool) -> RemoteEndpoints {
        RemoteEndpoints::new(
            list.iter().map(|s| s.to_string()).collect(),
            tls.then(|| TlsFiles {
                ca: "/nonexistent/ca.pem".into(),
                certificate: "/nonexistent/cert.pem".into(),
                key: "/nonexistent/key.pem".into(),
            }),
        )
    }

    #[test]
    fn plain_tcp_is_for_loopback_and_tls_needs_readable_certificates() {
        assert!(endpoints(&["tcp/127.0.0.1:7447"], false).check().is_ok());
        assert!(endpoints(&["tcp/[::1]:7447"], false).check().is_ok());
        assert!(endpoints(&["tcp/localhost:7447"], false).check().is_ok());
        let clear = endpoints(&["tcp/10.0.0.1:7447"], false)
            .check()
            .unwrap_err();
        assert!(clear.to_string().contains("loopback only"), "{clear}");
        let naked = endpoints(&["tls/10.0.0.1:7447"], false)
            .check()
            .unwrap_err();
        assert!(naked.to_string().contains("--tls-ca"), "{naked}");
        let unread = endpoints(&["tls/10.0.0.1:7447"], true).check().unwrap_err();
        assert!(
            unread.to_string().contains("/nonexistent/ca.pem"),
            "{unread}"
        );
        let form = endpoints(&["10.0.0.1:7447"], false).check().unwrap_err();
        assert!(form.to_string().contains("PROTO/HOST:PORT"), "{form}");
        let udp = endpoints(&["udp/127.0.0.1:7447"], false)
            .check()
            .unwrap_err();
        assert!(udp.to_string().contains("not served"), "{udp}");
        assert!(endpoints(&[], false).check().is_err());
    }

    #[test]
    fn a_seal_opens_only_with_the_runs_key_for_the_same_direction_subject_and_bytes() {
        let key = LinkKey::new("run-a", 42);
        let mut sealed = b"a frame".to_vec();
        key.seal_for(TO_AGENT, b"host:b", &mut sealed);
        assert_eq!(sealed.len(), 7 + SEAL_LEN);
        assert_eq!(
            key.open_for(TO_AGENT, b"host:b", &sealed),
            Some(&b"a frame"[..])
        );
        // Another secret, another run, the other direction, another host: refused.
        assert_eq!(
            LinkKey::new("run-a", 43).open_for(TO_AGENT, b"host:b", &sealed),
            None
        );
        assert_eq!(
            LinkKey::new("run-b", 42).open_for(TO_AGENT, b"host:b", &sealed),
            None
        );
        assert_eq!(key.open_for(TO_WORLD, b"host:b", &sealed), None);
        assert_eq!(key.open_for(TO_AGENT, b"host:c", &sealed), None);
        // One bit changed anywhere, or a seal cut short: refused.
        for i in 0..sealed.len() {
            let mut altered = sealed.clone();
            altered[i] ^= 1;
            assert_eq!(
                key.open_for(TO_AGENT, b"host:b", &altered),
                None,
                "byte {i}"
            );
        }
        assert_eq!(
            key.open_for(TO_AGENT, b"host:b", &sealed[..sealed.len() - 1]),
            None
        );
        assert_eq!(key.open_for(TO_AGENT, b"host:b", &sealed[..3]), None);
    }

    #[test]
    fn no_session_of_the_run_uses_shared_memory() {
        let c = endpoints(&["tcp/127.0.0.1:7447"], false)
            .config(true, Duration::ZERO)
            .expect("a configuration");
        assert_eq!(
            c.get_json("transport/shared_memory/enabled")
                .ok()
                .as_deref(),
            Some("false")
        );
    }
}
