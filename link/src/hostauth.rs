//! An agent host's certificate bound to its name, and its frames to both.
//!
//! Over TLS, mutual TLS says only that a party holds *some* certificate of the run's CA. A relay
//! therefore proves, in its join, that it holds the certificate of the host it calls itself:
//!
//! 1. the relay makes an ephemeral X25519 key and signs, with its certificate's private key,
//!    the join's [`transcript`] (the run, the host's name, the relay's node, the robots it asks
//!    for, its ephemeral key); the join carries the certificate, the ephemeral key and the
//!    signature ([`HostCredential::prove`]);
//! 2. the world checks that the certificate chains to the run's CA for client use, names the
//!    host (a DNS subjectAltName or the common name) and made the signature
//!    ([`HostAuthority::check`]); otherwise the relay is refused, naming both names;
//! 3. the world answers with its own ephemeral key; each side derives, from the X25519 secret
//!    and the run's key (so that the run's secret seals every frame still), one
//!    ChaCha20-Poly1305 key per direction for this host ([`FrameCipher`]).
//!
//! Every frame after the join is then encrypted and sealed for that host alone: a party holding
//! another host's certificate can neither serve this host's robots nor read their frames. Each
//! frame carries a counter (its nonce); a counter not above the last one taken is refused, so a
//! frame replayed is dropped. Without TLS (loopback `tcp/`), frames are sealed with the run's
//! key as before ([`crate::remote::LinkKey`]).

use crate::remote::{LinkKey, TlsFiles, TO_AGENT, TO_WORLD};
use crate::TransportError;
use ring::aead::{self, Aad, LessSafeKey, Nonce, UnboundKey};
use ring::agreement::{self, EphemeralPrivateKey, UnparsedPublicKey};
use ring::hkdf;
use ring::rand::SystemRandom;
use rustls::sign::SigningKey;
use rustls::SignatureScheme;
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer, UnixTime};
use sha2::{Digest, Sha256};
use std::sync::Arc;

/// The bytes a [`FrameCipher`] adds to a frame: the tag, then the counter.
pub(crate) const CIPHER_OVERHEAD: usize = 16 + 8;

/// The schemes a relay may sign its join with (TLS 1.3's), in the order they are preferred.
const SCHEMES: [SignatureScheme; 4] = [
    SignatureScheme::ED25519,
    SignatureScheme::ECDSA_NISTP256_SHA256,
    SignatureScheme::ECDSA_NISTP384_SHA384,
    SignatureScheme::RSA_PSS_SHA256,
];

fn verifier(scheme: u16) -> Option<&'static dyn rustls_pki_types::SignatureVerificationAlgorithm> {
    Some(match SignatureScheme::from(scheme) {
        SignatureScheme::ED25519 => webpki::ring::ED25519,
        SignatureScheme::ECDSA_NISTP256_SHA256 => webpki::ring::ECDSA_P256_SHA256,
        SignatureScheme::ECDSA_NISTP384_SHA384 => webpki::ring::ECDSA_P384_SHA384,
        SignatureScheme::RSA_PSS_SHA256 => webpki::ring::RSA_PSS_2048_8192_SHA256_LEGACY_KEY,
        _ => return None,
    })
}

fn protocol(message: String) -> TransportError {
    TransportError::Protocol(message)
}

/// What a relay's join asks for, hashed: the signature covers it, the frame keys derive from it.
pub(crate) fn transcript(
    run_id: &str,
    host: &str,
    node: u128,
    robots: &[u32],
    ephemeral: &[u8],
) -> [u8; 32] {
    let mut h = Sha256::new();
    h.update(b"cogswarm host join v1\0");
    h.update(run_id.as_bytes());
    h.update([0]);
    h.update(host.as_bytes());
    h.update([0]);
    h.update(node.to_le_bytes());
    h.update((robots.len() as u32).to_le_bytes());
    for k in robots {
        h.update(k.to_le_bytes());
    }
    h.update(ephemeral);
    h.finalize().into()
}

/// A relay's certificate and the key its joins are signed with (its `--tls-cert` and
/// `--tls-key`).
pub(crate) struct HostCredential {
    certificate: CertificateDer<'static>,
    key: Arc<dyn SigningKey>,
}

impl HostCredential {
    pub(crate) fn load(tls: &TlsFiles) -> Result<HostCredential, TransportError> {
        let certificate = CertificateDer::pem_file_iter(&tls.certificate)
            .ok()
            .and_then(|mut certs| certs.next())
            .and_then(Result::ok)
            .ok_or_else(|| {
                protocol(format!(
                    "--tls-cert {}: no PEM certificate in it",
                    tls.certificate.display()
                ))
            })?;
        let der = PrivateKeyDer::from_pem_file(&tls.key).map_err(|e| {
            protocol(format!(
                "--tls-key {}: no PEM private key in it: {e}",
                tls.key.display()
            ))
        })?;
        let key = rustls::crypto::ring::sign::any_supported_type(&der).map_err(|e| {
            protocol(format!(
                "--tls-key {}: a key that cannot sign: {e}",
                tls.key.display()
            ))
        })?;
        Ok(HostCredential { certificate, key })
    }

    /// The proof a join carries: the certificate, the ephemeral key and the signature of the
    /// join's transcript.
    pub(crate) fn prove(
        &self,
        transcript: &[u8; 32],
        ephemeral: &[u8],
    ) -> Result<Vec<u8>, TransportError> {
        let signer = self.key.choose_scheme(&SCHEMES).ok_or_else(|| {
            protocol(format!(
                "the host's key ({:?}) signs none of {SCHEMES:?}",
                self.key.algorithm()
            ))
        })?;
        let signature = signer
            .sign(transcript)
            .map_err(|e| protocol(format!("cannot sign the host's join: {e}")))?;
        let mut proof = Vec::new();
        put_block(&mut proof, &self.certificate);
        put_block(&mut proof, ephemeral);
        proof.extend_from_slice(&u16::from(signer.scheme()).to_le_bytes());
        put_block(&mut proof, &signature);
        Ok(proof)
    }
}

fn put_block(out: &mut Vec<u8>, bytes: &[u8]) {
    out.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
    out.extend_from_slice(bytes);
}

fn take_block<'a>(bytes: &'a [u8], at: &mut usize) -> Option<&'a [u8]> {
    let len = u32::from_le_bytes(bytes.get(*at..*at + 4)?.try_into().ok()?) as usize;
    let block = bytes.get(*at + 4..(*at + 4).checked_add(len)?)?;
    *at += 4 + len;
    Some(block)
}

/// A join's proof, read.
pub(crate) struct JoinProof<'a> {
    pub certificate: &'a [u8],
    pub ephemeral: &'a [u8],
    scheme: u16,
    signature: &'a [u8],
}

impl<'a> JoinProof<'a> {
    pub(crate) fn read(bytes: &'a [u8]) -> Option<JoinProof<'a>> {
        let mut at = 0;
        let certificate = take_block(bytes, &mut at)?;
        let ephemeral = take_block(bytes, &mut at)?;
        let scheme = u16::from_le_bytes(bytes.get(at..at + 2)?.try_into().ok()?);
        at += 2;
        let signature = take_block(bytes, &mut at)?;
        (at == bytes.len()).then_some(JoinProof {
            certificate,
            ephemeral,
            scheme,
            signature,
        })
    }
}

/// The names a certificate gives its holder: its DNS subjectAltNames, or where it has none, its
/// common names.
pub(crate) fn certificate_names(der: &[u8]) -> Vec<String> {
    let Ok((_, cert)) = x509_parser::parse_x509_certificate(der) else {
        return Vec::new();
    };
    let mut names: Vec<String> = Vec::new();
    if let Ok(Some(san)) = cert.subject_alternative_name() {
        for name in &san.value.general_names {
            if let x509_parser::extensions::GeneralName::DNSName(dns) = name {
                names.push(dns.to_string());
            }
        }
    }
    // The common name counts only where there is no DNS subjectAltName (RFC 6125, 6.4.4).
    if names.is_empty() {
        for cn in cert.subject().iter_common_name() {
            if let Ok(cn) = cn.as_str() {
                names.push(cn.to_string());
            }
        }
    }
    names
}

/// The run's CA as the world checks hosts' certificates against it (its `--tls-ca`).
pub(crate) struct HostAuthority {
    roots: Vec<CertificateDer<'static>>,
}

impl HostAuthority {
    pub(crate) fn load(tls: &TlsFiles) -> Result<HostAuthority, TransportError> {
        let roots: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(&tls.ca)
            .map_err(|e| protocol(format!("--tls-ca {}: {e}", tls.ca.display())))?
            .collect::<Result<_, _>>()
            .map_err(|e| protocol(format!("--tls-ca {}: {e}", tls.ca.display())))?;
        if roots.is_empty() {
            return Err(protocol(format!(
                "--tls-ca {}: no PEM certificate in it",
                tls.ca.display()
            )));
        }
        for root in &roots {
            webpki::anchor_from_trusted_cert(root).map_err(|e| {
                protocol(format!(
                    "--tls-ca {}: not a CA certificate: {e}",
                    tls.ca.display()
                ))
            })?;
        }
        Ok(HostAuthority { roots })
    }

    /// Checks the proof of the join of host `host` whose transcript is `transcript`: the
    /// certificate chains to the run's CA for client use, names `host`, and signed it. The
    /// error says why not, naming the host and what the certificate names.
    pub(crate) fn check(
        &self,
        host: &str,
        proof: &JoinProof<'_>,
        transcript: &[u8; 32],
    ) -> Result<(), String> {
        let der = CertificateDer::from(proof.certificate);
        let cert = webpki::EndEntityCert::try_from(&der)
            .map_err(|e| format!("host {host:?} sent a certificate that does not parse: {e}"))?;
        let anchors: Vec<_> = self
            .roots
            .iter()
            .filter_map(|r| webpki::anchor_from_trusted_cert(r).ok())
            .collect();
        cert.verify_for_usage(
            webpki::ALL_VERIFICATION_ALGS,
            &anchors,
            &[],
            UnixTime::now(),
            webpki::KeyUsage::client_auth(),
            None,
            None,
        )
        .map_err(|e| {
            format!(
                "the certificate host {host:?} joined with is not a client certificate of the \
                 run's CA (--tls-ca): {e}"
            )
        })?;
        let names = certificate_names(proof.certificate);
        if !names.iter().any(|n| n.eq_ignore_ascii_case(host)) {
            return Err(format!(
                "the certificate host {host:?} joined with names {names:?}, not {host:?}: a \
                 host joins with its own certificate"
            ));
        }
        let algorithm = verifier(proof.scheme).ok_or_else(|| {
            format!(
                "host {host:?} signed its join with scheme {:#06x}, which is not taken",
                proof.scheme
            )
        })?;
        cert.verify_signature(algorithm, transcript, proof.signature)
            .map_err(|e| {
                format!(
                    "host {host:?}'s join is not signed by its certificate's key (it holds the \
                     certificate, not its key): {e}"
                )
            })
    }
}

/// A fresh X25519 key for one join, and its public half.
pub(crate) fn ephemeral() -> Result<(EphemeralPrivateKey, Vec<u8>), TransportError> {
    let rng = SystemRandom::new();
    let private = EphemeralPrivateKey::generate(&agreement::X25519, &rng)
        .map_err(|_| protocol("cannot make an X25519 key (no randomness)".into()))?;
    let public = private
        .compute_public_key()
        .map_err(|_| protocol("cannot make an X25519 key".into()))?
        .as_ref()
        .to_vec();
    Ok((private, public))
}

/// Which end of a host's link a [`FrameCipher`] is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Side {
    World,
    Relay,
}

/// One host's frames, both ways: a ChaCha20-Poly1305 key per direction, derived from the
/// X25519 secret of the join and the run's key, and the counters that are the frames' nonces.
pub(crate) struct FrameCipher {
    send: LessSafeKey,
    send_direction: u8,
    receive: LessSafeKey,
    receive_direction: u8,
    subject: Vec<u8>,
    sent: u64,
    received: Option<u64>,
}

struct KeyLen;

impl hkdf::KeyType for KeyLen {
    fn len(&self) -> usize {
        aead::CHACHA20_POLY1305.key_len()
    }
}

impl FrameCipher {
    /// The keys of the join with `transcript`, from `mine` (this side's ephemeral key) and the
    /// other side's public key `theirs`; `world_key` is the world's ephemeral public key.
    pub(crate) fn agree(
        side: Side,
        mine: EphemeralPrivateKey,
        theirs: &[u8],
        world_key: &[u8],
        run_key: &LinkKey,
        subject: &[u8],
        transcript: &[u8; 32],
    ) -> Result<FrameCipher, TransportError> {
        let salt = run_key.derive(b"host frames", subject, transcript);
        let derive =
            |direction: u8, shared: &[u8]| -> Result<LessSafeKey, ring::error::Unspecified> {
                let prk = hkdf::Salt::new(hkdf::HKDF_SHA256, &salt).extract(shared);
                let mut bytes = [0u8; 32];
                prk.expand(&[b"cogswarm frames v1", &[direction], world_key], KeyLen)?
                    .fill(&mut bytes)?;
                Ok(LessSafeKey::new(UnboundKey::new(
                    &aead::CHACHA20_POLY1305,
                    &bytes,
                )?))
            };
        let (send_direction, receive_direction) = match side {
            Side::World => (TO_AGENT, TO_WORLD),
            Side::Relay => (TO_WORLD, TO_AGENT),
        };
        agreement::agree_ephemeral(
            mine,
            &UnparsedPublicKey::new(&agreement::X25519, theirs),
            |shared| -> Result<(LessSafeKey, LessSafeKey), ring::error::Unspecified> {
                Ok((
                    derive(send_direction, shared)?,
                    derive(receive_direction, shared)?,
                ))
            },
        )
        .ok()
        .and_then(Result::ok)
        .map(|(send, receive)| FrameCipher {
            send,
            send_direction,
            receive,
            receive_direction,
            subject: subject.to_vec(),
            sent: 0,
            received: None,
        })
        .ok_or_else(|| protocol("the host's key agreement failed (a malformed X25519 key)".into()))
    }

    fn nonce(counter: u64) -> Nonce {
        let mut n = [0u8; aead::NONCE_LEN];
        n[..8].copy_from_slice(&counter.to_le_bytes());
        Nonce::assume_unique_for_key(n)
    }

    fn aad(direction: u8, subject: &[u8]) -> Vec<u8> {
        let mut aad = Vec::with_capacity(1 + subject.len());
        aad.push(direction);
        aad.extend_from_slice(subject);
        aad
    }

    /// Encrypts `frame` in place and appends its tag and counter.
    pub(crate) fn seal(&mut self, frame: &mut Vec<u8>) -> Result<(), TransportError> {
        // Never a nonce twice: a counter that ran out ends the host's frames.
        self.sent = self
            .sent
            .checked_add(1)
            .ok_or_else(|| protocol("a host's frame counter ran out".into()))?;
        let counter = self.sent;
        self.send
            .seal_in_place_append_tag(
                Self::nonce(counter),
                Aad::from(Self::aad(self.send_direction, &self.subject)),
                frame,
            )
            .map_err(|_| protocol("cannot encrypt a host's frame".into()))?;
        frame.extend_from_slice(&counter.to_le_bytes());
        Ok(())
    }

    /// The frame inside `sealed`, if it opens with this host's key and its counter is above
    /// the last one taken.
    pub(crate) fn open(&mut self, sealed: &[u8]) -> Option<Vec<u8>> {
        let cut = sealed.len().checked_sub(8)?;
        let counter = u64::from_le_bytes(sealed[cut..].try_into().ok()?);
        if Some(counter) <= self.received {
            return None;
        }
        let mut bytes = sealed[..cut].to_vec();
        let plain = self
            .receive
            .open_in_place(
                Self::nonce(counter),
                Aad::from(Self::aad(self.receive_direction, &self.subject)),
                &mut bytes,
            )
            .ok()?
            .len();
        bytes.truncate(plain);
        self.received = Some(counter);
        Some(bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn testdata(name: &str) -> PathBuf {
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("testdata")
            .join(name)
    }

    fn files(host: &str) -> TlsFiles {
        TlsFiles {
            ca: testdata("ca.pem"),
            certificate: testdata(&format!("{host}.pem")),
            key: testdata(&format!("{host}.key")),
        }
    }

    /// The join of `cert_of`'s certificate and key by a relay calling itself `host`, checked
    /// by the world.
    fn join_as(host: &str, cert_of: &str) -> Result<(), String> {
        let credential = HostCredential::load(&files(cert_of)).expect("test credential");
        let authority = HostAuthority::load(&files("world")).expect("test CA");
        let (_, public) = ephemeral().unwrap();
        let t = transcript("run-1", host, 7, &[2, 3], &public);
        let proof = credential.prove(&t, &public).unwrap();
        let read = JoinProof::read(&proof).expect("a proof reads back");
        assert_eq!(read.ephemeral, &public[..]);
        authority.check(host, &read, &t)
    }

    #[test]
    fn a_host_joins_with_its_own_certificate_and_key_of_any_kind() {
        // P-256, named in a DNS subjectAltName (and the CN); in the CN only; in a DNS
        // subjectAltName only; an Ed25519 key; an RSA key.
        for host in ["hostb", "hostd", "hoste", "hostf", "hostg"] {
            join_as(host, host).unwrap_or_else(|e| panic!("{host}: {e}"));
        }
    }

    #[test]
    fn another_hosts_certificate_a_foreign_ca_or_a_server_certificate_is_refused() {
        let other = join_as("hostb", "hostc").unwrap_err();
        assert!(
            other.contains("\"hostb\"") && other.contains("hostc"),
            "{other}"
        );
        // hoste's common name is "somebody", but its certificate has a DNS subjectAltName:
        // the common name does not name a host then.
        let by_cn = join_as("somebody", "hoste").unwrap_err();
        assert!(by_cn.contains("[\"hoste\"]"), "{by_cn}");
        let foreign = join_as("hostb", "rogue").unwrap_err();
        assert!(foreign.contains("run's CA"), "{foreign}");
        let server = join_as("hosth", "hosth").unwrap_err();
        assert!(server.contains("client certificate"), "{server}");
    }

    #[test]
    fn a_signature_holds_for_its_transcript_only() {
        let credential = HostCredential::load(&files("hostb")).unwrap();
        let authority = HostAuthority::load(&files("world")).unwrap();
        let (_, public) = ephemeral().unwrap();
        let t = transcript("run-1", "hostb", 7, &[2, 3], &public);
        let proof = credential.prove(&t, &public).unwrap();
        let read = JoinProof::read(&proof).unwrap();
        // Other robots, another node, another run: the same proof does not hold.
        for other in [
            transcript("run-1", "hostb", 7, &[2, 3, 4], &public),
            transcript("run-1", "hostb", 8, &[2, 3], &public),
            transcript("run-2", "hostb", 7, &[2, 3], &public),
        ] {
            let e = authority.check("hostb", &read, &other).unwrap_err();
            assert!(e.contains("not signed"), "{e}");
        }
        // A proof cut short does not read.
        assert!(JoinProof::read(&proof[..proof.len() - 1]).is_none());
    }

    /// The two ends of one join, the world with `world_key`, the relay with `relay_key`.
    fn pair(world_key: &LinkKey, relay_key: &LinkKey) -> (FrameCipher, FrameCipher) {
        let subject = b"host:hostb";
        let (relay_private, relay_public) = ephemeral().unwrap();
        let (world_private, world_public) = ephemeral().unwrap();
        let t = transcript("run-1", "hostb", 7, &[2, 3], &relay_public);
        let world = FrameCipher::agree(
            Side::World,
            world_private,
            &relay_public,
            &world_public,
            world_key,
            subject,
            &t,
        )
        .unwrap();
        let relay = FrameCipher::agree(
            Side::Relay,
            relay_private,
            &world_public,
            &world_public,
            relay_key,
            subject,
            &t,
        )
        .unwrap();
        (world, relay)
    }

    #[test]
    fn frames_open_once_in_their_direction_and_for_their_host_only() {
        let key = LinkKey::new("run-1", 42);
        let (mut world, mut relay) = pair(&key, &key);
        let mut down = b"a tick frame".to_vec();
        world.seal(&mut down).unwrap();
        assert_eq!(down.len(), 12 + CIPHER_OVERHEAD);
        assert!(!down.windows(4).any(|w| w == b"tick"), "encrypted");
        // Not in the other direction, and not from another join (another host's keys).
        assert_eq!(world.open(&down), None);
        let (_, mut other_relay) = pair(&key, &key);
        assert_eq!(other_relay.open(&down), None);
        assert_eq!(relay.open(&down).as_deref(), Some(&b"a tick frame"[..]));
        // Replayed: refused.
        assert_eq!(relay.open(&down), None);
        let mut up = b"answers".to_vec();
        relay.seal(&mut up).unwrap();
        for i in 0..up.len() {
            let mut altered = up.clone();
            altered[i] ^= 1;
            assert_eq!(world.open(&altered), None, "byte {i}");
        }
        assert_eq!(world.open(&up).as_deref(), Some(&b"answers"[..]));
        // The keys also derive from the run's secret: a relay with another secret opens
        // nothing of the same join.
        let (mut world, mut relay) = pair(&key, &LinkKey::new("run-1", 43));
        let mut frame = b"x".to_vec();
        world.seal(&mut frame).unwrap();
        assert_eq!(relay.open(&frame), None);
    }
}
