//! `ipiv keystore`: make an SROS2 keystore with the node set's enclaves, sign the node set's
//! governance into one (sros2's), and check an enclave as a node would before it starts ([`crate::ros::framework::keystore`],
//! [`crate::ros::framework::security`]).

use std::path::PathBuf;

use crate::ros::framework::{keystore, security};

#[derive(Debug, clap::Subcommand)]
pub enum KeystoreCommand {
    /// Make KEYSTORE (sros2's layout) if it has no CA yet, and every enclave of the node set
    /// it lacks (/ipiv/sim, /ipiv/noise, /ipiv/policy, /ipiv/monitor, /ipiv/recorder,
    /// /ipiv/live_view), each allowed only its own topics; what exists is kept.
    Create {
        /// The keystore directory (ROS_SECURITY_KEYSTORE's value).
        keystore: PathBuf,
    },
    /// Sign the node set's governance (authenticated participants only, discovery, liveliness
    /// and every RTPS message encrypted) into KEYSTORE with its permissions CA, replacing what
    /// is there — for a keystore made by sros2, whose default asks for per-topic protection,
    /// under which RustDDS delivers nothing. Needs private/permissions_ca.key.pem.
    Governance { keystore: PathBuf },
    /// Check ENCLAVE's files in KEYSTORE as a node checks them before it starts (their
    /// presence, parsing, signatures, validity), naming the first bad one.
    Check {
        keystore: PathBuf,
        /// The enclave, e.g. /ipiv/policy.
        enclave: String,
    },
}

pub fn keystore(c: KeystoreCommand) -> anyhow::Result<()> {
    match c {
        KeystoreCommand::Create { keystore: dir } => {
            let made = keystore::create(&dir, &keystore::node_set_grants())?;
            if made.is_empty() {
                println!("{}: every enclave of the node set is there", dir.display());
            } else {
                println!("{}: made {}", dir.display(), made.join(", "));
            }
            Ok(())
        }
        KeystoreCommand::Governance { keystore: dir } => {
            let signed = keystore::set_governance(&dir)?;
            println!(
                "{}: the node set's governance, signed by {}",
                signed.display(),
                dir.join("public/permissions_ca.cert.pem").display()
            );
            Ok(())
        }
        KeystoreCommand::Check { keystore, enclave } => {
            let s = security::Settings {
                keystore,
                enclave,
                strategy: security::Strategy::Enforce,
            };
            if let Some(e) = security::locate(&s)? {
                println!("{} ({}): valid", e.name, e.dir.display());
            }
            Ok(())
        }
    }
}
