//! DDS Security chosen as ROS 2 chooses it (rcl's `rcl_get_security_options_from_environment`):
//! `ROS_SECURITY_ENABLE=true` turns it on; the enclave is `ROS_SECURITY_ENCLAVE_OVERRIDE`, else
//! the process's `--enclave`, else `/`; its files are `ROS_SECURITY_KEYSTORE/enclaves/<enclave>`;
//! `ROS_SECURITY_STRATEGY=Enforce` refuses to start without them (any other value: a process
//! whose enclave directory is missing runs without security, with a warning — ROS 2's
//! permissive strategy). An enclave directory that exists is checked before any DDS traffic,
//! under either strategy: the six files RustDDS reads, parsed, the identity signed by the
//! identity CA and inside its validity (RustDDS checks neither date), the key the
//! certificate's, unencrypted (RustDDS reads no password) and EC P-256 (the identities RustDDS
//! verifies), both documents signed by the permissions CA, and the governance free of the
//! per-topic protection RustDDS cannot deliver under; the first problem is named with its
//! file. `ipiv run --secure` gives each of its processes its enclave
//! ([`configure`]).

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use openssl::pkcs7::{Pkcs7, Pkcs7Flags};
use openssl::pkey::{Id, PKey};
use openssl::stack::Stack;
use openssl::x509::store::X509StoreBuilder;
use openssl::x509::X509;

use crate::error::{Error, Result};

/// What happens when the enclave's files are missing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Strategy {
    /// No valid files, no start.
    Enforce,
    /// Missing files: run without security (with a warning).
    Permissive,
}

/// The security a process asks for: its keystore, enclave name and strategy.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Settings {
    pub keystore: PathBuf,
    pub enclave: String,
    pub strategy: Strategy,
}

impl Settings {
    /// The node set's enclave of `node` in `keystore`, enforced (what `ipiv run --secure`
    /// gives each of its processes).
    pub fn node_set(keystore: &Path, node: &str) -> Self {
        Self {
            keystore: keystore.to_path_buf(),
            enclave: enclave_of(node),
            strategy: Strategy::Enforce,
        }
    }
}

/// The enclave a process of the node set runs in (`sim` → `/ipiv/sim`).
pub fn enclave_of(node: &str) -> String {
    format!("/ipiv/{node}")
}

/// An enclave whose files were found and checked.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Enclave {
    pub name: String,
    pub dir: PathBuf,
}

/// The files of an enclave directory, as RustDDS reads them.
pub const FILES: [&str; 6] = [
    "identity_ca.cert.pem",
    "cert.pem",
    "key.pem",
    "permissions_ca.cert.pem",
    "governance.p7s",
    "permissions.p7s",
];

/// This process's `--enclave`, and security set by the process itself (`ipiv run`'s).
static ENCLAVE_ARG: OnceLock<String> = OnceLock::new();
static CONFIGURED: OnceLock<Settings> = OnceLock::new();

/// Records this process's `--enclave` (the first one given wins).
pub fn set_enclave_arg(name: &str) {
    let _ = ENCLAVE_ARG.set(name.to_string());
}

/// Makes this process use `settings` whatever its environment says (`ipiv run --secure` for
/// its children and its own monitor); the first call wins.
pub fn configure(settings: Settings) {
    let _ = CONFIGURED.set(settings);
}

/// The enclave this process runs in, checked: from [`configure`], else the environment and
/// `--enclave`; None without security.
pub fn enclave() -> Result<Option<Enclave>> {
    let settings = match CONFIGURED.get() {
        Some(s) => Some(s.clone()),
        None => {
            let var = |k: &str| std::env::var(k).ok();
            from_vars(
                var("ROS_SECURITY_ENABLE").as_deref(),
                var("ROS_SECURITY_STRATEGY").as_deref(),
                var("ROS_SECURITY_KEYSTORE").as_deref(),
                var("ROS_SECURITY_ENCLAVE_OVERRIDE").as_deref(),
                ENCLAVE_ARG.get().map(String::as_str),
            )?
        }
    };
    settings.map_or(Ok(None), |s| locate(&s))
}

/// The settings the variables ask for (unset = None) with the process's `--enclave`, or why
/// they cannot be followed.
pub fn from_vars(
    enable: Option<&str>,
    strategy: Option<&str>,
    keystore: Option<&str>,
    enclave_override: Option<&str>,
    enclave_arg: Option<&str>,
) -> Result<Option<Settings>> {
    if enable != Some("true") {
        if let Some(e) = enable.filter(|e| !e.is_empty() && !e.eq_ignore_ascii_case("false")) {
            tracing::warn!(
                "ROS_SECURITY_ENABLE={e:?}: security is off (ROS 2 turns it on only for \"true\")"
            );
        }
        return Ok(None);
    }
    let strategy = match strategy {
        Some("Enforce") => Strategy::Enforce,
        None | Some("") | Some("Permissive") => Strategy::Permissive,
        Some(other) => {
            tracing::warn!(
                "ROS_SECURITY_STRATEGY={other:?} is not Enforce: permissive, as ROS 2 takes it"
            );
            Strategy::Permissive
        }
    };
    let enclave = enclave_override
        .filter(|e| !e.is_empty())
        .or(enclave_arg)
        .unwrap_or("/")
        .to_string();
    let Some(keystore) = keystore.filter(|k| !k.is_empty()) else {
        return match strategy {
            Strategy::Enforce => Err(Error::invalid(
                "ROS_SECURITY_KEYSTORE",
                "not set, with ROS_SECURITY_ENABLE=true and ROS_SECURITY_STRATEGY=Enforce",
            )),
            Strategy::Permissive => {
                tracing::warn!("ROS_SECURITY_ENABLE=true without ROS_SECURITY_KEYSTORE: running WITHOUT security (permissive)");
                Ok(None)
            }
        };
    };
    Ok(Some(Settings {
        keystore: PathBuf::from(keystore),
        enclave,
        strategy,
    }))
}

/// The enclave `settings` name, its files checked (None: missing under the permissive
/// strategy).
pub fn locate(settings: &Settings) -> Result<Option<Enclave>> {
    let dir = enclave_dir(&settings.keystore, &settings.enclave)?;
    if !dir.is_dir() {
        let why = format!(
            "enclave {} has no directory {} in keystore {}",
            settings.enclave,
            dir.display(),
            settings.keystore.display()
        );
        return match settings.strategy {
            Strategy::Enforce => Err(Error::invalid("security", why)),
            Strategy::Permissive => {
                tracing::warn!("{why}: running WITHOUT security (permissive)");
                Ok(None)
            }
        };
    }
    check(&dir)?;
    Ok(Some(Enclave {
        name: settings.enclave.clone(),
        dir,
    }))
}

/// The directory of enclave `name` in `keystore` (`/ipiv/sim` → `enclaves/ipiv/sim`), or
/// why the name is not one: it must be absolute, without empty, `.` or `..` parts.
pub fn enclave_dir(keystore: &Path, name: &str) -> Result<PathBuf> {
    let bad = |why: &str| Error::invalid("enclave", format!("{name:?} ({why})"));
    let rest = name
        .strip_prefix('/')
        .ok_or_else(|| bad("an enclave name starts with /"))?;
    let mut dir = keystore.join("enclaves");
    if rest.is_empty() {
        return Ok(dir);
    }
    for part in rest.split('/') {
        if part.is_empty() || part == "." || part == ".." {
            return Err(bad("empty, . or .. parts are not allowed"));
        }
        dir.push(part);
    }
    Ok(dir)
}

/// What is wrong with file `name` in `dir`.
fn bad(dir: &Path, name: &str, why: impl std::fmt::Display) -> Error {
    Error::invalid(dir.join(name).display().to_string(), why.to_string())
}

/// Checks enclave directory `dir` as described at the top, naming the first bad file.
pub fn check(dir: &Path) -> Result<()> {
    let read = |name: &str| std::fs::read(dir.join(name)).map_err(|e| bad(dir, name, e));
    let mut bytes = std::collections::BTreeMap::new();
    for name in FILES {
        bytes.insert(name, read(name)?);
    }
    let cert = |name: &'static str| {
        X509::from_pem(&bytes[name])
            .map_err(|e| bad(dir, name, format!("not a PEM certificate ({e})")))
    };
    let identity_ca = cert("identity_ca.cert.pem")?;
    let permissions_ca = cert("permissions_ca.cert.pem")?;
    let own = cert("cert.pem")?;
    let now = openssl::asn1::Asn1Time::days_from_now(0)
        .map_err(|e| Error::invalid("security", e.to_string()))?;
    for (name, c) in [
        ("identity_ca.cert.pem", &identity_ca),
        ("permissions_ca.cert.pem", &permissions_ca),
        ("cert.pem", &own),
    ] {
        if c.not_after() < now {
            return Err(bad(dir, name, format!("expired on {}", c.not_after())));
        }
        if c.not_before() > now {
            return Err(bad(
                dir,
                name,
                format!("not valid before {}", c.not_before()),
            ));
        }
    }
    // (no password: an encrypted key fails here instead of prompting for one)
    let no_password = |_: &mut [u8]| Ok(0);
    let key = PKey::private_key_from_pem_callback(&bytes["key.pem"], no_password).map_err(|e| {
        bad(
            dir,
            "key.pem",
            format!("not an unencrypted PEM private key (RustDDS reads no password; {e})"),
        )
    })?;
    let ec_p256 = key.id() == Id::EC
        && key.ec_key().ok().and_then(|k| k.group().curve_name())
            == Some(openssl::nid::Nid::X9_62_PRIME256V1);
    if !ec_p256 {
        return Err(bad(
            dir,
            "key.pem",
            "not an EC P-256 key (the identities RustDDS verifies)",
        ));
    }
    let own_key = own.public_key().map_err(|e| bad(dir, "cert.pem", e))?;
    if !own_key.public_eq(&key) {
        return Err(bad(dir, "key.pem", "not the key of cert.pem"));
    }
    let ca_key = identity_ca
        .public_key()
        .map_err(|e| bad(dir, "identity_ca.cert.pem", e))?;
    if !own.verify(&ca_key).unwrap_or(false) {
        return Err(bad(dir, "cert.pem", "not signed by identity_ca.cert.pem"));
    }
    for doc in ["governance.p7s", "permissions.p7s"] {
        let content =
            verify_signed(&bytes[doc], &permissions_ca).map_err(|why| bad(dir, doc, why))?;
        if doc == "governance.p7s" {
            if let Some(why) = unsupported_protection(&String::from_utf8_lossy(&content)) {
                return Err(bad(dir, doc, why));
            }
        }
    }
    Ok(())
}

/// Checks that enclave `dir` (already [`check`]ed) may join `domain`: its governance has a
/// rule and its permissions a grant for it (sros2 writes only the `ROS_DOMAIN_ID` it was run
/// with) — else RustDDS refuses the participant without saying why.
pub fn check_domain(dir: &Path, domain: u16) -> Result<()> {
    for doc in ["governance.p7s", "permissions.p7s"] {
        let bytes = std::fs::read(dir.join(doc)).map_err(|e| bad(dir, doc, e))?;
        let content = Pkcs7::from_smime(&bytes)
            .ok()
            .and_then(|(_, c)| c)
            .ok_or_else(|| bad(dir, doc, "not an S/MIME signed document"))?;
        let ranges = domain_ranges(&String::from_utf8_lossy(&content));
        if !ranges.iter().any(|r| r.contains(&domain)) {
            let mut named: Vec<String> = ranges
                .iter()
                .map(|r| match r.start() == r.end() {
                    true => r.start().to_string(),
                    false => format!("{}–{}", r.start(), r.end()),
                })
                .collect();
            named.dedup();
            let what = if doc == "governance.p7s" {
                "rules"
            } else {
                "grants"
            };
            return Err(bad(
                dir,
                doc,
                format!(
                    "its {what} name domains {} only, not ROS_DOMAIN_ID {domain}",
                    if named.is_empty() {
                        "none".to_string()
                    } else {
                        named.join(", ")
                    }
                ),
            ));
        }
    }
    Ok(())
}

/// Every domain a DDS Security document's `<domains>` elements name outside its deny rules:
/// `<id>` and `<id_range>` (a range without `<min>` starts at 0, one without `<max>` runs to
/// the last domain).
fn domain_ranges(xml: &str) -> Vec<std::ops::RangeInclusive<u16>> {
    let inner = |s: &str, tag: &str| -> Option<u16> {
        let from = s.find(&format!("<{tag}>"))? + tag.len() + 2;
        let to = s[from..].find('<')? + from;
        s[from..to].trim().parse().ok()
    };
    let mut allowed = String::new();
    let mut rest = xml;
    while let Some(i) = rest.find("<deny_rule>") {
        allowed += &rest[..i];
        rest = rest[i..]
            .split_once("</deny_rule>")
            .map_or("", |(_, after)| after);
    }
    allowed += rest;
    let mut out = Vec::new();
    for block in allowed.split("<domains>").skip(1) {
        let block = block.split("</domains>").next().unwrap_or("");
        for id in block.split("<id>").skip(1) {
            if let Some(n) = inner(&format!("<id>{id}"), "id") {
                out.push(n..=n);
            }
        }
        for r in block.split("<id_range>").skip(1) {
            let r = r.split("</id_range>").next().unwrap_or("");
            let (lo, hi) = (inner(r, "min"), inner(r, "max"));
            if lo.is_some() || hi.is_some() {
                out.push(lo.unwrap_or(0)..=hi.unwrap_or(u16::MAX));
            }
        }
    }
    out
}

/// Why the governance document `xml` cannot carry the node set, if it cannot: a topic rule
/// asking for per-topic metadata or data protection (sros2's default encrypts both), under
/// which RustDDS 0.15.1 delivers no sample between two of its participants (its decoder finds
/// no key material for the endpoints). Whole-message protection (`rtps_protection_kind`)
/// works.
pub fn unsupported_protection(xml: &str) -> Option<String> {
    for tag in ["metadata_protection_kind", "data_protection_kind"] {
        let open = format!("<{tag}>");
        for part in xml.split(open.as_str()).skip(1) {
            let value = part.split('<').next().unwrap_or("").trim();
            if value != "NONE" {
                return Some(format!(
                    "its topic rule asks for {tag} {value}: RustDDS 0.15.1 delivers no sample \
                     under per-topic protection (sros2's default); `ipiv keystore governance \
                     KEYSTORE` signs the node set's instead (every RTPS message encrypted)"
                ));
            }
        }
    }
    None
}

/// Checks that S/MIME document `smime` is signed by `ca`: its signed content, or the reason
/// it is not.
fn verify_signed(smime: &[u8], ca: &X509) -> std::result::Result<Vec<u8>, String> {
    let (p7, content) =
        Pkcs7::from_smime(smime).map_err(|e| format!("not an S/MIME signed document ({e})"))?;
    let content =
        content.ok_or("no signed content (expected a detached multipart/signed document)")?;
    let mut store = X509StoreBuilder::new().map_err(|e| e.to_string())?;
    store.add_cert(ca.clone()).map_err(|e| e.to_string())?;
    let store = store.build();
    let mut certs = Stack::new().map_err(|e| e.to_string())?;
    certs.push(ca.clone()).map_err(|e| e.to_string())?;
    // the signature is checked against its signer's certificate (not that certificate's
    // S/MIME purpose: sros2's CA carries none) ...
    p7.verify(&certs, &store, Some(&content), None, Pkcs7Flags::NOVERIFY)
        .map_err(|e| format!("its signature does not verify ({e})"))?;
    // ... and the signer must be the CA itself (as RustDDS checks it: a certificate the CA
    // signed, an enclave's own, does not sign documents)
    let signers = p7
        .signers(&certs, Pkcs7Flags::empty())
        .map_err(|e| format!("no signer ({e})"))?;
    let ca_key = ca.public_key().map_err(|e| e.to_string())?;
    let by_ca = |s: &openssl::x509::X509Ref| s.public_key().is_ok_and(|k| k.public_eq(&ca_key));
    if signers.is_empty() || !signers.iter().all(by_ca) {
        return Err("not signed by permissions_ca.cert.pem".to_string());
    }
    Ok(content)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ros::framework::keystore::{self, Authority};

    fn vars(
        enable: Option<&str>,
        strategy: Option<&str>,
        keystore: Option<&str>,
        over: Option<&str>,
        arg: Option<&str>,
    ) -> Result<Option<Settings>> {
        from_vars(enable, strategy, keystore, over, arg)
    }

    #[test]
    fn enclave_names_map_to_directories_and_bad_ones_are_refused() {
        let k = Path::new("/k");
        assert_eq!(
            enclave_dir(k, "/ipiv/sim").unwrap(),
            Path::new("/k/enclaves/ipiv/sim")
        );
        assert_eq!(enclave_dir(k, "/").unwrap(), Path::new("/k/enclaves"));
        for bad in ["ipiv/sim", "/ipiv/../x", "/ipiv//sim", "/."] {
            let e = enclave_dir(k, bad).unwrap_err().to_string();
            assert!(e.contains("enclave") && e.contains(bad), "{e}");
        }
    }

    #[test]
    fn the_variables_are_read_as_rcl_reads_them() {
        assert_eq!(
            vars(None, Some("Enforce"), Some("/k"), None, None).unwrap(),
            None
        );
        assert_eq!(
            vars(Some("True"), None, Some("/k"), None, None).unwrap(),
            None
        );
        let s = vars(
            Some("true"),
            Some("Enforce"),
            Some("/k"),
            None,
            Some("/ipiv/sim"),
        )
        .unwrap()
        .unwrap();
        assert_eq!(
            s,
            Settings {
                keystore: "/k".into(),
                enclave: "/ipiv/sim".into(),
                strategy: Strategy::Enforce
            }
        );
        let s = vars(
            Some("true"),
            None,
            Some("/k"),
            Some("/x"),
            Some("/ipiv/sim"),
        )
        .unwrap()
        .unwrap();
        assert_eq!(
            (s.enclave.as_str(), s.strategy),
            ("/x", Strategy::Permissive)
        );
        let s = vars(Some("true"), Some("enforce"), Some("/k"), None, None)
            .unwrap()
            .unwrap();
        assert_eq!(
            (s.enclave.as_str(), s.strategy),
            ("/", Strategy::Permissive)
        );
        let e = vars(Some("true"), Some("Enforce"), None, None, None).unwrap_err();
        assert!(e.to_string().contains("ROS_SECURITY_KEYSTORE"), "{e}");
        assert_eq!(vars(Some("true"), None, None, None, None).unwrap(), None);
    }

    fn store() -> (tempfile::TempDir, keystore::Grant) {
        let dir = tempfile::tempdir().unwrap();
        let grant = keystore::node_set_grants().remove(0);
        keystore::create(dir.path(), std::slice::from_ref(&grant)).unwrap();
        (dir, grant)
    }

    #[test]
    fn a_made_enclave_passes_and_a_missing_one_is_refused_under_enforce() {
        let (dir, grant) = store();
        let settings = |enclave: &str, strategy| Settings {
            keystore: dir.path().into(),
            enclave: enclave.into(),
            strategy,
        };
        let found = locate(&settings(&grant.enclave, Strategy::Enforce))
            .unwrap()
            .unwrap();
        assert_eq!(found.dir, dir.path().join("enclaves/ipiv/sim"));
        let e = locate(&settings("/ipiv/nobody", Strategy::Enforce)).unwrap_err();
        assert!(e.to_string().contains("/ipiv/nobody"), "{e}");
        assert_eq!(
            locate(&settings("/ipiv/nobody", Strategy::Permissive)).unwrap(),
            None
        );
        // making it again keeps what is there
        let made = keystore::create(dir.path(), &keystore::node_set_grants()).unwrap();
        assert!(!made.contains(&grant.enclave) && made.contains(&"/ipiv/policy".to_string()));
        check(&found.dir).unwrap();
    }

    /// Every file is named when it is missing, truncated or from another CA; an expired
    /// identity and a foreign signature too.
    #[test]
    fn a_governance_with_per_topic_protection_is_refused_and_set_governance_mends_it() {
        let (dir, _) = store();
        let enclave = dir.path().join("enclaves/ipiv/sim");
        // sros2's default: each topic's metadata and data encrypted, signed by the right CA
        let sros2_like = keystore::governance_xml()
            .replace(
                "<metadata_protection_kind>NONE",
                "<metadata_protection_kind>ENCRYPT",
            )
            .replace(
                "<data_protection_kind>NONE",
                "<data_protection_kind>ENCRYPT",
            );
        let ca = Authority::load(dir.path()).unwrap();
        let signed = dir.path().join("enclaves/governance.p7s");
        std::fs::write(&signed, ca.sign(sros2_like.as_bytes()).unwrap()).unwrap();
        // this enclave holds a copy instead of the link
        let own = enclave.join("governance.p7s");
        std::fs::remove_file(&own).unwrap();
        std::fs::copy(&signed, &own).unwrap();
        let e = check(&enclave).unwrap_err().to_string();
        assert!(e.contains("governance.p7s"), "{e}");
        assert!(e.contains("metadata_protection_kind ENCRYPT"), "{e}");
        assert!(e.contains("ipiv keystore governance"), "{e}");
        assert_eq!(keystore::set_governance(dir.path()).unwrap(), signed);
        check(&enclave).unwrap();
        assert_eq!(unsupported_protection(&keystore::governance_xml()), None);
        let only_data = keystore::governance_xml()
            .replace("<data_protection_kind>NONE", "<data_protection_kind>SIGN");
        assert!(unsupported_protection(&only_data).is_some_and(|w| w.contains("SIGN")));
    }

    #[test]
    fn an_enclave_for_another_domain_is_refused_naming_its_domains() {
        let (dir, grant) = store();
        let enclave = dir.path().join("enclaves/ipiv/sim");
        check_domain(&enclave, 17).unwrap();
        // permissions for domain 0 only, as sros2 writes them when ROS_DOMAIN_ID was unset
        let (lo, hi) = keystore::DOMAINS;
        let xml = keystore::permissions_xml(&grant, 0, 10).replace(
            &format!("<id_range><min>{lo}</min><max>{hi}</max></id_range>"),
            "<id>0</id>",
        );
        assert!(xml.contains("<id>0</id>"), "{xml}");
        let ca = Authority::load(dir.path()).unwrap();
        std::fs::write(
            enclave.join("permissions.p7s"),
            ca.sign(xml.as_bytes()).unwrap(),
        )
        .unwrap();
        check(&enclave).unwrap();
        check_domain(&enclave, 0).unwrap();
        let e = check_domain(&enclave, 17).unwrap_err().to_string();
        assert!(
            e.contains("permissions.p7s") && e.contains("domains 0 only"),
            "{e}"
        );
        assert_eq!(
            domain_ranges("<domains><id_range><min>5</min></id_range></domains>"),
            [5..=u16::MAX]
        );
        assert_eq!(
            domain_ranges("<domains><id_range><max>9</max></id_range></domains>"),
            [0..=9]
        );
        let denied =
            "<deny_rule><domains><id>7</id></domains></deny_rule><domains><id>3</id></domains>";
        assert_eq!(domain_ranges(denied), [3..=3]);
        assert_eq!(domain_ranges("<x/>"), []);
        // a governance without a rule for the domain
        let governance = keystore::governance_xml().replace(
            &format!("<id_range><min>{lo}</min><max>{hi}</max></id_range>"),
            "<id>0</id>",
        );
        std::fs::write(
            dir.path().join("enclaves/governance.p7s"),
            ca.sign(governance.as_bytes()).unwrap(),
        )
        .unwrap();
        let e = check_domain(&enclave, 17).unwrap_err().to_string();
        assert!(
            e.contains("governance.p7s") && e.contains("rules name domains 0 only"),
            "{e}"
        );
    }

    #[test]
    fn bad_files_are_refused_by_name() {
        let (dir, grant) = store();
        let enclave = dir.path().join("enclaves/ipiv/sim");
        let refused = |needle: &str| {
            let e = check(&enclave).unwrap_err().to_string();
            assert!(e.contains(needle), "{needle}: {e}");
        };
        for name in FILES {
            let path = enclave.join(name);
            let original = std::fs::read(&path).unwrap();
            std::fs::remove_file(&path).unwrap();
            refused(name);
            std::fs::write(&path, &original[..original.len() / 2]).unwrap();
            refused(name);
            std::fs::remove_file(&path).unwrap();
            std::fs::write(&path, &original).unwrap();
            check(&enclave).unwrap();
        }
        // the enclave's own key certified by another CA
        let other = Authority::new("otherCA").unwrap();
        let key_pem = std::fs::read(enclave.join("key.pem")).unwrap();
        let key = openssl::pkey::PKey::private_key_from_pem(&key_pem).unwrap();
        let cert = other.certify(&grant.enclave, &key, (0, 10)).unwrap();
        let own = std::fs::read(enclave.join("cert.pem")).unwrap();
        std::fs::write(enclave.join("cert.pem"), cert.to_pem().unwrap()).unwrap();
        refused("not signed by identity_ca.cert.pem");
        std::fs::write(enclave.join("cert.pem"), own).unwrap();
        // the key encrypted: refused, not a password prompt
        let cipher = openssl::symm::Cipher::aes_256_cbc();
        let locked = key
            .private_key_to_pem_pkcs8_passphrase(cipher, b"pw")
            .unwrap();
        std::fs::write(enclave.join("key.pem"), locked).unwrap();
        refused("unencrypted");
        std::fs::write(enclave.join("key.pem"), &key_pem).unwrap();
        // permissions signed by the enclave's own key, which the CA certified
        let xml = std::fs::read(enclave.join("permissions.xml")).unwrap();
        let ca = Authority::load(dir.path()).unwrap();
        let by_enclave = Authority {
            key,
            cert: X509::from_pem(&std::fs::read(enclave.join("cert.pem")).unwrap()).unwrap(),
        };
        std::fs::write(
            enclave.join("permissions.p7s"),
            by_enclave.sign(&xml).unwrap(),
        )
        .unwrap();
        refused("permissions.p7s");
        std::fs::write(enclave.join("permissions.p7s"), ca.sign(&xml).unwrap()).unwrap();
        check(&enclave).unwrap();
        // permissions signed by another CA
        let xml = std::fs::read(enclave.join("permissions.xml")).unwrap();
        std::fs::write(enclave.join("permissions.p7s"), other.sign(&xml).unwrap()).unwrap();
        refused("permissions.p7s");
        // an expired identity, signed by the right CA
        keystore::write_enclave(dir.path(), &ca, &grant, (-20, 10)).unwrap();
        refused("expired");
        keystore::write_enclave(dir.path(), &ca, &grant, (0, 10)).unwrap();
        check(&enclave).unwrap();
    }
}
