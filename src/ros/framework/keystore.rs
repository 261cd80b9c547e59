//! An SROS2 keystore for the node set: one certificate authority (EC P-256, as sros2 makes
//! it), a signed governance that encrypts discovery, liveliness and every message, and
//! an enclave per process of the node set whose signed permissions grant it only what it
//! publishes and reads (only the policy may publish `/cartpole/command`, only the simulator
//! `/cartpole/state` …). The layout is sros2's (`ros2 security create_keystore`,
//! `create_enclave`): `public/` (the CA certificate, as `ca`, `identity_ca` and
//! `permissions_ca`), `private/` (the CA key), `enclaves/governance.{xml,p7s}` and
//! `enclaves/<enclave path>/` with `cert.pem`, `key.pem`, `permissions.{xml,p7s}` and links to
//! the CA certificates and the governance — what [`crate::ros::framework::security`] reads,
//! and what a keystore made by sros2 itself holds. Documents are signed as S/MIME with
//! SHA-256 on the CA's key (`openssl smime -sign -text`), the only form RustDDS verifies.

use std::path::{Path, PathBuf};

use openssl::ec::{EcGroup, EcKey};
use openssl::hash::MessageDigest;
use openssl::nid::Nid;
use openssl::pkcs7::{Pkcs7, Pkcs7Flags};
use openssl::pkey::{PKey, Private};
use openssl::stack::Stack;
use openssl::x509::extension::{BasicConstraints, KeyUsage};
use openssl::x509::{X509Builder, X509NameBuilder, X509};

use crate::error::{Error, Result};
use crate::ros::framework::security::{enclave_dir, enclave_of};
use crate::wire::topics;

/// How long a certificate and a grant made here stay valid (sros2's ten years).
pub const VALID_DAYS: u32 = 3650;

/// The CA's common name (sros2's).
pub const CA_NAME: &str = "sros2CA";

/// The domains the node set's governance and grants cover: every one ROS 2 allows.
pub const DOMAINS: (u16, u16) = (0, crate::ros::framework::context::MAX_DOMAIN_ID);

/// What one enclave may do: the DDS topics it may publish and subscribe to (`rt/` topics,
/// `rq/`/`rr/` service topics, glob patterns allowed).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Grant {
    /// The enclave's name, e.g. `/ipiv/sim` (also its certificate's `CN`).
    pub enclave: String,
    pub publish: Vec<String>,
    pub subscribe: Vec<String>,
}

/// A ROS topic's DDS name (`/cartpole/state` → `rt/cartpole/state`).
fn rt(name: &str) -> String {
    format!("rt{name}")
}

/// What every process of the node set needs besides its data: ros2-client's discovery
/// information, `/rosout`, `/parameter_events`, `/diagnostics`, `/clock` (read), and the
/// services and topics under its own node name (parameters, lifecycle).
fn common(node: &str) -> (Vec<String>, Vec<String>) {
    let publish = vec![
        "ros_discovery_info".to_string(),
        rt(topics::ROSOUT.name),
        rt(topics::PARAMETER_EVENTS.name),
        rt(topics::ROS_DIAGNOSTICS.name),
        format!("rr/ipiv/{node}/*"),
        format!("rt/ipiv/{node}/*"),
    ];
    let subscribe = vec![
        "ros_discovery_info".to_string(),
        // (ros2-client's node spinner reads the simulated time)
        "rt/clock".to_string(),
        format!("rq/ipiv/{node}/*"),
    ];
    (publish, subscribe)
}

/// The node set's enclaves, one per process, each with least privilege: the three nodes, the
/// launcher's monitor (a lifecycle client of each node), the recorder and the live view. (No
/// bag player: its enclave could publish every topic, commands included.)
pub fn node_set_grants() -> Vec<Grant> {
    let data = |ts: &[&str]| ts.iter().map(|t| rt(t)).collect::<Vec<_>>();
    let recorded: Vec<&str> = topics::RECORDED.iter().map(|t| t.name).collect();
    let lifecycle_client = |pub_: &mut Vec<String>, sub: &mut Vec<String>| {
        for n in ["sim", "noise", "policy"] {
            pub_.push(format!("rq/ipiv/{n}/change_stateRequest"));
            sub.push(format!("rr/ipiv/{n}/change_stateReply"));
        }
    };
    let grant = |node: &str, publish: &[&str], subscribe: &[&str]| {
        let (mut p, mut s) = common(node);
        p.extend(data(publish));
        s.extend(data(subscribe));
        if node == "monitor" {
            lifecycle_client(&mut p, &mut s);
        }
        Grant {
            enclave: enclave_of(node),
            publish: p,
            subscribe: s,
        }
    };
    let (state, obs, cmd, diag) = (
        topics::STATE.name,
        topics::OBSERVATION.name,
        topics::COMMAND.name,
        topics::DIAGNOSTICS.name,
    );
    vec![
        grant("sim", &[state], &[cmd]),
        grant("noise", &[obs], &[state]),
        grant("policy", &[cmd, diag], &[obs]),
        grant(
            "monitor",
            &[],
            &[state, obs, cmd, diag, topics::PARAMETER_EVENTS.name],
        ),
        grant("recorder", &[], &recorded),
        grant("live_view", &[], &recorded),
    ]
}

/// What went wrong making a keystore, naming the file.
fn failed(path: &Path, what: &str, e: impl std::fmt::Display) -> Error {
    Error::invalid(path.display().to_string(), format!("{what}: {e}"))
}

/// The governance document: authenticated participants only, join access control, and
/// discovery, liveliness and every RTPS message encrypted (AES-GCM; data included). Unlike
/// sros2's default (messages signed, each topic's metadata and data encrypted), the topic
/// rule protects nothing more: RustDDS 0.15.1's per-topic protection loses its endpoints'
/// keys between our processes (its decoder reports missing key material on every sample, and
/// nothing is delivered), while whole-message encryption works.
pub fn governance_xml() -> String {
    let (lo, hi) = DOMAINS;
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_governance.xsd">
  <domain_access_rules>
    <domain_rule>
      <domains>
        <id_range><min>{lo}</min><max>{hi}</max></id_range>
      </domains>
      <allow_unauthenticated_participants>false</allow_unauthenticated_participants>
      <enable_join_access_control>true</enable_join_access_control>
      <discovery_protection_kind>ENCRYPT</discovery_protection_kind>
      <liveliness_protection_kind>ENCRYPT</liveliness_protection_kind>
      <rtps_protection_kind>ENCRYPT</rtps_protection_kind>
      <topic_access_rules>
        <topic_rule>
          <topic_expression>*</topic_expression>
          <enable_discovery_protection>true</enable_discovery_protection>
          <enable_liveliness_protection>true</enable_liveliness_protection>
          <enable_read_access_control>true</enable_read_access_control>
          <enable_write_access_control>true</enable_write_access_control>
          <metadata_protection_kind>NONE</metadata_protection_kind>
          <data_protection_kind>NONE</data_protection_kind>
        </topic_rule>
      </topic_access_rules>
    </domain_rule>
  </domain_access_rules>
</dds>
"#
    )
}

/// The permissions document of one grant, valid from now for `days` days (negative: a grant
/// that has already run out, for tests).
pub fn permissions_xml(grant: &Grant, from_days: i64, days: i64) -> String {
    let at = |d: i64| chrono::Utc::now() + chrono::Duration::days(d);
    permissions_xml_of(&[(grant, at(from_days), at(from_days + days))])
}

/// A permissions document of several grants, each valid between its two times (RustDDS uses
/// the first grant for the subject that is valid now).
pub fn permissions_xml_of(
    grants: &[(
        &Grant,
        chrono::DateTime<chrono::Utc>,
        chrono::DateTime<chrono::Utc>,
    )],
) -> String {
    let (lo, hi) = DOMAINS;
    let topics = |ts: &[String]| {
        ts.iter()
            .map(|t| format!("            <topic>{t}</topic>\n"))
            .collect::<String>()
    };
    let xml_time = |t: &chrono::DateTime<chrono::Utc>| t.format("%Y-%m-%dT%H:%M:%S").to_string();
    let mut body = String::new();
    for (grant, before, after) in grants {
        body += &format!(
            r#"    <grant name="{name}">
      <subject_name>CN={name}</subject_name>
      <validity>
        <not_before>{before}</not_before>
        <not_after>{after}</not_after>
      </validity>
      <allow_rule>
        <domains>
          <id_range><min>{lo}</min><max>{hi}</max></id_range>
        </domains>
        <publish>
          <topics>
{publish}          </topics>
        </publish>
        <subscribe>
          <topics>
{subscribe}          </topics>
        </subscribe>
      </allow_rule>
      <default>DENY</default>
    </grant>
"#,
            name = grant.enclave,
            before = xml_time(before),
            after = xml_time(after),
            publish = topics(&grant.publish),
            subscribe = topics(&grant.subscribe),
        );
    }
    format!(
        r#"<?xml version="1.0" encoding="UTF-8"?>
<dds xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance" xsi:noNamespaceSchemaLocation="http://www.omg.org/spec/DDS-SECURITY/20170901/omg_shared_ca_permissions.xsd">
  <permissions>
{body}  </permissions>
</dds>
"#
    )
}

/// A certificate authority: its key and self-signed certificate.
pub struct Authority {
    pub key: PKey<Private>,
    pub cert: X509,
}

/// A new EC P-256 key.
fn new_key() -> std::result::Result<PKey<Private>, openssl::error::ErrorStack> {
    let group = EcGroup::from_curve_name(Nid::X9_62_PRIME256V1)?;
    PKey::from_ec_key(EcKey::generate(&group)?)
}

/// A certificate for `cn` on `key`, signed by `issuer` (self-signed if None), valid from
/// `from_days` days from now for `days` days.
fn certificate(
    cn: &str,
    key: &PKey<Private>,
    issuer: Option<&Authority>,
    (from_days, days): (i64, i64),
) -> std::result::Result<X509, openssl::error::ErrorStack> {
    // Valid from a minute ago: a check made at once by a reader of the coarse clock (glibc's
    // time(), OpenSSL's "now") can be a few ms behind this clock, across a second's boundary —
    // a fresh-clone test run once refused a just-made certificate as "not valid before" its
    // own second.
    let now = chrono::Utc::now().timestamp() - CLOCK_SLACK_S;
    let window = (now + from_days * 86_400, now + (from_days + days) * 86_400);
    certificate_between(cn, key, issuer, window)
}

/// How far back a new certificate's validity starts (seconds).
const CLOCK_SLACK_S: i64 = 60;

/// [`certificate`] valid between two Unix times (seconds).
fn certificate_between(
    cn: &str,
    key: &PKey<Private>,
    issuer: Option<&Authority>,
    (not_before, not_after): (i64, i64),
) -> std::result::Result<X509, openssl::error::ErrorStack> {
    let mut name = X509NameBuilder::new()?;
    name.append_entry_by_nid(Nid::COMMONNAME, cn)?;
    let name = name.build();
    let mut b = X509Builder::new()?;
    b.set_version(2)?;
    let mut serial = openssl::bn::BigNum::new()?;
    serial.rand(63, openssl::bn::MsbOption::MAYBE_ZERO, false)?;
    let serial = serial.to_asn1_integer()?;
    b.set_serial_number(&serial)?;
    b.set_subject_name(&name)?;
    b.set_issuer_name(issuer.map_or(&name, |i| i.cert.subject_name()))?;
    b.set_pubkey(key)?;
    let at = |t: i64| openssl::asn1::Asn1Time::from_unix(t as libc::time_t);
    let (before, after) = (at(not_before)?, at(not_after)?);
    b.set_not_before(&before)?;
    b.set_not_after(&after)?;
    if issuer.is_none() {
        b.append_extension(BasicConstraints::new().critical().ca().build()?)?;
        b.append_extension(
            KeyUsage::new()
                .critical()
                .key_cert_sign()
                .crl_sign()
                .digital_signature()
                .build()?,
        )?;
    } else {
        b.append_extension(BasicConstraints::new().critical().build()?)?;
        b.append_extension(KeyUsage::new().critical().digital_signature().build()?)?;
    }
    b.sign(issuer.map_or(key, |i| &i.key), MessageDigest::sha256())?;
    Ok(b.build())
}

impl Authority {
    /// A new CA named `cn`, valid for [`VALID_DAYS`].
    pub fn new(cn: &str) -> Result<Self> {
        let key = new_key().map_err(|e| Error::invalid("keystore", format!("a CA key: {e}")))?;
        let cert = certificate(cn, &key, None, (0, i64::from(VALID_DAYS)))
            .map_err(|e| Error::invalid("keystore", format!("the CA certificate: {e}")))?;
        Ok(Self { key, cert })
    }

    /// The CA of an existing keystore (sros2's or ours): `public/ca.cert.pem` and
    /// `private/ca.key.pem`.
    pub fn load(keystore: &Path) -> Result<Self> {
        Self::load_role(keystore, "ca")
    }

    /// One CA of an existing keystore by its role's file names (`ca`, `identity_ca`,
    /// `permissions_ca`): `public/<role>.cert.pem` and `private/<role>.key.pem`.
    pub fn load_role(keystore: &Path, role: &str) -> Result<Self> {
        let cert_path = keystore.join(format!("public/{role}.cert.pem"));
        let key_path = keystore.join(format!("private/{role}.key.pem"));
        let read = |p: &Path| std::fs::read(p).map_err(|e| failed(p, "reading it", e));
        let cert = X509::from_pem(&read(&cert_path)?)
            .map_err(|e| failed(&cert_path, "not a PEM certificate", e))?;
        let key = PKey::private_key_from_pem_callback(&read(&key_path)?, |_: &mut [u8]| Ok(0))
            .map_err(|e| failed(&key_path, "not an unencrypted PEM private key", e))?;
        let matches = cert.public_key().is_ok_and(|k| k.public_eq(&key));
        if !matches {
            return Err(failed(&key_path, "not the key of", cert_path.display()));
        }
        Ok(Self { key, cert })
    }

    /// `document` signed as detached S/MIME (text; SHA-256, OpenSSL's digest for an EC P-256
    /// key), as RustDDS and sros2 read it.
    pub fn sign(&self, document: &[u8]) -> Result<Vec<u8>> {
        let flags = Pkcs7Flags::DETACHED | Pkcs7Flags::TEXT;
        let sign = || {
            let none: Stack<X509> = Stack::new()?;
            let p7 = Pkcs7::sign(&self.cert, &self.key, &none, document, flags)?;
            p7.to_smime(document, flags)
        };
        sign().map_err(|e| Error::invalid("keystore", format!("signing a document: {e}")))
    }

    /// An identity for enclave `cn`: a new key and its certificate, valid from `from_days`
    /// for `days` days.
    pub fn identity(&self, cn: &str, validity: (i64, i64)) -> Result<(PKey<Private>, X509)> {
        let key =
            new_key().map_err(|e| Error::invalid("keystore", format!("the key of {cn}: {e}")))?;
        let cert = self.certify(cn, &key, validity)?;
        Ok((key, cert))
    }

    /// [`Authority::certify`] between two times (to the second): an identity that runs out
    /// while a test runs.
    pub fn certify_between(
        &self,
        cn: &str,
        key: &PKey<Private>,
        not_before: chrono::DateTime<chrono::Utc>,
        not_after: chrono::DateTime<chrono::Utc>,
    ) -> Result<X509> {
        let window = (not_before.timestamp(), not_after.timestamp());
        certificate_between(cn, key, Some(self), window)
            .map_err(|e| Error::invalid("keystore", format!("the identity of {cn}: {e}")))
    }

    /// A certificate for `cn` on `key`, signed by this CA, valid from `from_days` for `days`
    /// days.
    pub fn certify(&self, cn: &str, key: &PKey<Private>, validity: (i64, i64)) -> Result<X509> {
        certificate(cn, key, Some(self), validity)
            .map_err(|e| Error::invalid("keystore", format!("the identity of {cn}: {e}")))
    }
}

/// Writes `bytes` to `path` (its parent made), private (0600) if `private`.
fn write(path: &Path, bytes: &[u8], private: bool) -> Result<()> {
    use std::os::unix::fs::OpenOptionsExt;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).map_err(|e| failed(dir, "creating it", e))?;
    }
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create(true).truncate(true);
    if private {
        o.mode(0o600);
    }
    use std::io::Write as _;
    o.open(path)
        .and_then(|mut f| {
            if private {
                // (an existing file keeps its mode on open: set it)
                use std::os::unix::fs::PermissionsExt;
                f.set_permissions(std::fs::Permissions::from_mode(0o600))?;
            }
            f.write_all(bytes)
        })
        .map_err(|e| failed(path, "writing it", e))
}

/// A relative symbolic link at `link` to `target` (both under the keystore), replacing one
/// there.
fn link(target: &Path, link: &Path) -> Result<()> {
    let from = link.parent().unwrap_or(Path::new("."));
    let depth = from.components().count();
    let common = target
        .components()
        .zip(from.components())
        .take_while(|(a, b)| a == b)
        .count();
    let mut rel = PathBuf::new();
    for _ in common..depth {
        rel.push("..");
    }
    rel.extend(target.components().skip(common));
    let _ = std::fs::remove_file(link);
    std::os::unix::fs::symlink(&rel, link).map_err(|e| failed(link, "linking it", e))
}

/// Makes `keystore` if it has no CA yet (the CA, the governance), then every one of `grants`
/// whose enclave has no certificate yet; returns the enclaves made. An existing keystore
/// (sros2's too) keeps its CA, governance and enclaves.
pub fn create(keystore: &Path, grants: &[Grant]) -> Result<Vec<String>> {
    let ca_cert = keystore.join("public/ca.cert.pem");
    let mut missing = Vec::new();
    for g in grants {
        if !enclave_dir(keystore, &g.enclave)?.join("cert.pem").exists() {
            missing.push(g);
        }
    }
    if ca_cert.exists() && missing.is_empty() {
        return Ok(Vec::new()); // (the CA's key, perhaps kept elsewhere, is not needed)
    }
    let ca = if ca_cert.exists() {
        Authority::load(keystore)?
    } else {
        let ca = Authority::new(CA_NAME)?;
        let pem = |r: std::result::Result<Vec<u8>, _>| {
            r.map_err(|e: openssl::error::ErrorStack| Error::invalid("keystore", e.to_string()))
        };
        write(&ca_cert, &pem(ca.cert.to_pem())?, false)?;
        write(
            &keystore.join("private/ca.key.pem"),
            &pem(ca.key.private_key_to_pem_pkcs8())?,
            true,
        )?;
        for role in ["identity_ca", "permissions_ca"] {
            link(&ca_cert, &keystore.join(format!("public/{role}.cert.pem")))?;
            link(
                &keystore.join("private/ca.key.pem"),
                &keystore.join(format!("private/{role}.key.pem")),
            )?;
        }
        let governance = governance_xml();
        write(
            &keystore.join("enclaves/governance.xml"),
            governance.as_bytes(),
            false,
        )?;
        write(
            &keystore.join("enclaves/governance.p7s"),
            &ca.sign(governance.as_bytes())?,
            false,
        )?;
        ca
    };
    let mut made = Vec::new();
    for g in missing {
        write_enclave(keystore, &ca, g, (0, i64::from(VALID_DAYS)))?;
        made.push(g.enclave.clone());
    }
    Ok(made)
}

/// Replaces `keystore`'s governance (`enclaves/governance.xml` and the `governance.p7s` its
/// enclaves link to) with the node set's ([`governance_xml`]), signed by the keystore's
/// permissions CA — for a keystore made by sros2, whose default asks for the per-topic
/// protection RustDDS cannot deliver under. Returns the signed file.
pub fn set_governance(keystore: &Path) -> Result<std::path::PathBuf> {
    let ca = Authority::load_role(keystore, "permissions_ca")?;
    let governance = governance_xml();
    let signed_bytes = ca.sign(governance.as_bytes())?; // (signed before anything is written)
    let signed = keystore.join("enclaves/governance.p7s");
    write(&signed, &signed_bytes, false)?;
    write(
        &keystore.join("enclaves/governance.xml"),
        governance.as_bytes(),
        false,
    )?;
    // an enclave holding a copy instead of the link gets the new one too
    for copy in governance_copies(&keystore.join("enclaves"))? {
        write(&copy, &signed_bytes, false)?;
    }
    Ok(signed)
}

/// The `governance.p7s` files below `dir`'s enclave directories that are files of their own,
/// not links.
fn governance_copies(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut found = Vec::new();
    let mut todo = vec![dir.to_path_buf()];
    while let Some(d) = todo.pop() {
        let entries = std::fs::read_dir(&d).map_err(|e| failed(&d, "reading it", e))?;
        for entry in entries {
            let entry = entry.map_err(|e| failed(&d, "reading it", e))?;
            let (path, kind) = (entry.path(), entry.file_type());
            let kind = kind.map_err(|e| failed(&path, "reading it", e))?;
            if kind.is_dir() {
                todo.push(path);
            } else if kind.is_file() && d != dir && entry.file_name() == "governance.p7s" {
                found.push(path);
            }
        }
    }
    Ok(found)
}

/// Writes enclave `grant` into `keystore`, signed by `ca`: its identity valid for
/// `validity` (from, days, relative to now) and its permissions for the same time.
pub fn write_enclave(
    keystore: &Path,
    ca: &Authority,
    grant: &Grant,
    validity: (i64, i64),
) -> Result<()> {
    let dir = enclave_dir(keystore, &grant.enclave)?;
    let (key, cert) = ca.identity(&grant.enclave, validity)?;
    let pem = |r: std::result::Result<Vec<u8>, openssl::error::ErrorStack>| {
        r.map_err(|e| Error::invalid("keystore", e.to_string()))
    };
    write(
        &dir.join("key.pem"),
        &pem(key.private_key_to_pem_pkcs8())?,
        true,
    )?;
    write(&dir.join("cert.pem"), &pem(cert.to_pem())?, false)?;
    let permissions = permissions_xml(grant, validity.0, validity.1);
    write(&dir.join("permissions.xml"), permissions.as_bytes(), false)?;
    write(
        &dir.join("permissions.p7s"),
        &ca.sign(permissions.as_bytes())?,
        false,
    )?;
    for role in ["identity_ca", "permissions_ca"] {
        link(
            &keystore.join(format!("public/{role}.cert.pem")),
            &dir.join(format!("{role}.cert.pem")),
        )?;
    }
    link(
        &keystore.join("enclaves/governance.p7s"),
        &dir.join("governance.p7s"),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_policy_publishes_commands_and_only_the_simulator_states() {
        let grants = node_set_grants();
        let publishers = |topic: &str| -> Vec<&str> {
            grants
                .iter()
                .filter(|g| g.publish.iter().any(|t| t == topic))
                .map(|g| g.enclave.as_str())
                .collect()
        };
        assert_eq!(publishers("rt/cartpole/command"), ["/ipiv/policy"]);
        assert_eq!(publishers("rt/cartpole/state"), ["/ipiv/sim"]);
        assert_eq!(publishers("rt/cartpole/observation"), ["/ipiv/noise"]);
        assert_eq!(publishers("rt/ipiv/diagnostics"), ["/ipiv/policy"]);
        // no wildcard reaches another node's topics
        for g in &grants {
            for t in g.publish.iter().chain(&g.subscribe) {
                if t.contains('*') {
                    let node = g.enclave.trim_start_matches("/ipiv/");
                    assert!(t.contains(&format!("/ipiv/{node}/")), "{}: {t}", g.enclave);
                }
            }
        }
    }

    #[test]
    fn links_are_relative_within_the_keystore() {
        let dir = tempfile::tempdir().unwrap();
        let k = dir.path();
        std::fs::create_dir_all(k.join("public")).unwrap();
        std::fs::create_dir_all(k.join("enclaves/ipiv/sim")).unwrap();
        std::fs::write(k.join("public/ca.cert.pem"), b"x").unwrap();
        let l = k.join("enclaves/ipiv/sim/identity_ca.cert.pem");
        link(&k.join("public/ca.cert.pem"), &l).unwrap();
        assert_eq!(
            std::fs::read_link(&l).unwrap(),
            Path::new("../../../public/ca.cert.pem")
        );
        assert_eq!(std::fs::read(&l).unwrap(), b"x");
    }
}
