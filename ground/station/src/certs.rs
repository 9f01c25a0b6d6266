//! `sar ground certs`: everything a first secured deployment needs, in one directory: a CA,
//! certificates for the router, the vehicles and the ground stations (mutual TLS), a
//! user/password dictionary with a random password per identity, and the Zenoh
//! configurations of the router (with the access control of the roles), of each vehicle
//! and of a viewer and an operator station.
//!
//! Invariant: every file refers to the others by absolute path, so a configuration works
//! from any directory; the CA's key stays in this directory (it is not needed on a vehicle).

use anyhow::Context;
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose,
};
use std::path::{Path, PathBuf};

/// What `certs` makes.
pub struct Plan {
    pub out: PathBuf,
    /// Names (and addresses) the router is reached by: its certificate's subject names.
    pub router_names: Vec<String>,
    pub vehicles: Vec<String>,
    /// Endpoint the vehicles and stations connect to.
    pub router_endpoint: String,
}

/// 128 random bits from the kernel, as hex.
fn password() -> anyhow::Result<String> {
    use std::io::Read;
    let mut b = [0u8; 16];
    std::fs::File::open("/dev/urandom")
        .and_then(|mut f| f.read_exact(&mut b))
        .context("reading /dev/urandom")?;
    Ok(b.iter().map(|x| format!("{x:02x}")).collect())
}

fn leaf(
    name: &str,
    sans: Vec<String>,
    server: bool,
    issuer: &Issuer<'static, KeyPair>,
    dir: &Path,
) -> anyhow::Result<()> {
    let mut p = CertificateParams::new(sans).context("certificate names")?;
    p.distinguished_name.push(DnType::CommonName, name);
    p.use_authority_key_identifier_extension = true;
    p.key_usages.push(KeyUsagePurpose::DigitalSignature);
    p.extended_key_usages.push(if server {
        ExtendedKeyUsagePurpose::ServerAuth
    } else {
        ExtendedKeyUsagePurpose::ClientAuth
    });
    let key = KeyPair::generate()?;
    let cert = p.signed_by(&key, issuer)?;
    write(dir, &format!("{name}.pem"), &cert.pem())?;
    write(dir, &format!("{name}-key.pem"), &key.serialize_pem())
}

fn write(dir: &Path, name: &str, text: &str) -> anyhow::Result<()> {
    let p = dir.join(name);
    std::fs::write(&p, text).with_context(|| format!("writing {}", p.display()))
}

/// The TLS part of a Zenoh configuration: mutual TLS with the CA, this identity's pair.
fn tls(dir: &Path, name: &str, listen: bool) -> serde_json::Value {
    let f = |n: String| dir.join(n).display().to_string();
    let mut t = serde_json::json!({
        "root_ca_certificate": f("ca.pem".into()),
        "enable_mtls": true,
        "verify_name_on_connect": true,
    });
    let side = if listen { "listen" } else { "connect" };
    t[format!("{side}_private_key")] = f(format!("{name}-key.pem")).into();
    t[format!("{side}_certificate")] = f(format!("{name}.pem")).into();
    t
}

/// The stations' user names (one per role) and whether the role may command.
pub const STATIONS: [(&str, bool); 2] = [("viewer", false), ("operator", true)];

/// The access control of the router, deny by default. What comes *in* is what matters:
/// a vehicle publishes and answers only under its own `sar/<id>/**`; a station subscribes
/// and asks for anything, publishes only its own heartbeat (`sar/ground/<user>/heartbeat`,
/// its authenticated identity), and only an operator's command queries pass. What goes
/// *out* to anyone is what was let in.
pub fn acl(vehicles: &[String]) -> serde_json::Value {
    let all = [
        "put",
        "delete",
        "declare_subscriber",
        "query",
        "reply",
        "declare_queryable",
        "liveliness_token",
        "liveliness_query",
        "declare_liveliness_subscriber",
    ];
    let listen = [
        "declare_subscriber",
        "liveliness_query",
        "declare_liveliness_subscriber",
    ];
    let mut rules = vec![
        serde_json::json!({"id": "deliver", "messages": all, "flows": ["egress"], "permission": "allow",
            "key_exprs": ["sar/**"]}),
        serde_json::json!({"id": "listen", "messages": listen, "flows": ["ingress"], "permission": "allow",
            "key_exprs": ["sar/**"]}),
        serde_json::json!({"id": "ask", "messages": ["query"], "flows": ["ingress"], "permission": "allow",
            "key_exprs": ["sar/**"]}),
        serde_json::json!({"id": "no-commands", "messages": ["query"], "flows": ["ingress"], "permission": "deny",
            "key_exprs": ["sar/*/cmd/**"]}),
    ];
    let mut subjects = Vec::new();
    let mut policies = Vec::new();
    for v in vehicles {
        rules.push(serde_json::json!({"id": format!("own-{v}"),
            "messages": ["put", "delete", "reply", "declare_queryable", "liveliness_token"],
            "flows": ["ingress"], "permission": "allow", "key_exprs": [format!("sar/{v}/**")]}));
        subjects.push(serde_json::json!({"id": format!("vehicle-{v}"), "usernames": [v]}));
        policies.push(serde_json::json!({"id": format!("vehicle-{v}"),
            "rules": ["deliver", "listen", format!("own-{v}")], "subjects": [format!("vehicle-{v}")]}));
    }
    for (user, commands) in STATIONS {
        rules.push(serde_json::json!({"id": format!("heartbeat-{user}"),
            "messages": ["put", "delete", "declare_queryable", "liveliness_token"], "flows": ["ingress"],
            "permission": "allow", "key_exprs": [format!("sar/ground/{user}/heartbeat")]}));
        subjects.push(serde_json::json!({"id": format!("station-{user}"), "usernames": [user]}));
        let mut r = vec![
            "deliver".to_string(),
            "listen".into(),
            "ask".into(),
            format!("heartbeat-{user}"),
        ];
        if !commands {
            r.push("no-commands".into());
        }
        policies.push(serde_json::json!({"id": format!("station-{user}"), "rules": r,
            "subjects": [format!("station-{user}")]}));
    }
    serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

pub fn make(plan: &Plan) -> anyhow::Result<Vec<PathBuf>> {
    let dir = &plan.out;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let dir = &dir.canonicalize()?;
    let mut ca = CertificateParams::new(Vec::<String>::new())?;
    ca.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca.distinguished_name.push(DnType::CommonName, "SAR ground CA");
    ca.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::CrlSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    let ca_key = KeyPair::generate()?;
    let ca_cert = ca.self_signed(&ca_key)?;
    write(dir, "ca.pem", &ca_cert.pem())?;
    write(dir, "ca-key.pem", &ca_key.serialize_pem())?;
    let issuer = Issuer::new(ca, ca_key);
    leaf("router", plan.router_names.clone(), true, &issuer, dir)?;
    let mut users = String::new();
    let mut written = vec![dir.join("ca.pem")];
    let mut client = |name: &str, role_user: &str| -> anyhow::Result<PathBuf> {
        leaf(name, vec![name.to_string()], false, &issuer, dir)?;
        let pw = password()?;
        users.push_str(&format!("{role_user}:{pw}\n"));
        let cfg = serde_json::json!({
            "mode": "client",
            "connect": {"endpoints": [plan.router_endpoint]},
            "scouting": {"multicast": {"enabled": false}},
            "transport": {
                "link": {"tls": tls(dir, name, false)},
                "auth": {"usrpwd": {"user": role_user, "password": pw}},
            },
        });
        let path = dir.join(format!("{name}.json5"));
        std::fs::write(&path, serde_json::to_string_pretty(&cfg)?)?;
        Ok(path)
    };
    for v in &plan.vehicles {
        written.push(client(v, v)?);
    }
    for (user, _) in STATIONS {
        written.push(client(user, user)?);
    }
    write(dir, "users.txt", &users)?;
    let router = serde_json::json!({
        "mode": "router",
        "listen": {"endpoints": [plan.router_endpoint]},
        "scouting": {"multicast": {"enabled": false}},
        "transport": {
            "link": {"tls": tls(dir, "router", true)},
            "auth": {"usrpwd": {"dictionary_file": dir.join("users.txt").display().to_string()}},
        },
        "access_control": acl(&plan.vehicles),
    });
    let path = dir.join("router.json5");
    std::fs::write(&path, serde_json::to_string_pretty(&router)?)?;
    written.push(path);
    Ok(written)
}
