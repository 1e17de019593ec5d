//! Agents on other hosts, end to end: `cogswarm run --remote` serves some robots over Zenoh and
//! `cogswarm agents` on another "host" is that host's relay: it joins once for its robots and
//! runs their agents on its own iceoryx2 services. As root, the world's host and each agents' host
//! are network namespaces, each agent host's veth on a bridge in the world's, and the link is mutual
//! TLS with certificates made here by `openssl` (one per host, named for it); otherwise (no root, or no `ip netns`) the hosts
//! share 127.0.0.1 with plain TCP, and the tests that need a cut link or certificates say why they
//! are skipped. No shared memory is shared between the world and a relay (each has its own run
//! key), and none is left behind by either.
//!
//! Zenoh's multicast scouting is off (the link's configuration); every address is the veth's or
//! loopback.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};
use tests::{
    binary, comparable, eventually, fault_records, read_json, run_ok, temp_dir, wait_exit, Reaped,
};

const SECRET: &str = "424242";
const PORT: u16 = 7447;

fn sh(program: &str, args: &[&str]) -> bool {
    Command::new(program)
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// The "hosts" of a test: the world's and one or more agent hosts, each a network namespace with
/// a veth to a bridge in the world's (as root), or all the loopback of this one.
struct Hosts {
    namespaces: Option<Network>,
    world_ip: String,
    /// The agent hosts' names, in the order of their namespaces (a relay of another name runs on
    /// the first).
    names: Vec<String>,
    certs: Option<Certificates>,
    _dir: tempfile::TempDir,
}

/// The namespaces of a test's hosts.
struct Network {
    world: String,
    /// Each agent host's namespace and its end of the veth.
    agents: Vec<(String, String)>,
}

static NEXT_NET: AtomicU32 = AtomicU32::new(0);

impl Hosts {
    /// The world's host and one agent host (every relay runs there).
    fn new() -> Hosts {
        Hosts::with_agent_hosts(&["agent"])
    }

    /// The world's host and one agent host per name, each relay on the host of its name.
    fn with_agent_hosts(names: &[&str]) -> Hosts {
        let dir = temp_dir();
        let k = NEXT_NET.fetch_add(1, Ordering::SeqCst);
        let tag = format!("{}{k}", std::process::id() % 100_000);
        let world = format!("csw-w{tag}");
        let bridge = format!("br{tag}");
        // SAFETY: getuid has no preconditions.
        let root = unsafe { libc::getuid() } == 0;
        let net = 200 + (std::process::id() % 50) as u8;
        let world_ip = format!("10.{net}.{k}.1");
        let in_world = |args: &[&str]| sh("ip", &[&["-n", world.as_str()][..], args].concat());
        let mut made = root
            && sh("ip", &["netns", "add", &world])
            && in_world(&["link", "set", "lo", "up"])
            && in_world(&["link", "add", &bridge, "type", "bridge"])
            && in_world(&["addr", "add", &format!("{world_ip}/24"), "dev", &bridge])
            && in_world(&["link", "set", &bridge, "up"]);
        let mut agents = Vec::new();
        for i in 0..names.len() {
            if !made {
                break;
            }
            let (ns, vw, va) = (
                format!("csw-a{tag}-{i}"),
                format!("vw{tag}-{i}"),
                format!("va{tag}-{i}"),
            );
            let ip = format!("10.{net}.{k}.{}/24", i + 2);
            let in_agents = |args: &[&str]| sh("ip", &[&["-n", ns.as_str()][..], args].concat());
            made = sh("ip", &["netns", "add", &ns])
                && sh(
                    "ip",
                    &["link", "add", &vw, "type", "veth", "peer", "name", &va],
                )
                && sh("ip", &["link", "set", &vw, "netns", &world])
                && sh("ip", &["link", "set", &va, "netns", &ns])
                && in_world(&["link", "set", &vw, "master", &bridge])
                && in_world(&["link", "set", &vw, "up"])
                && in_agents(&["addr", "add", &ip, "dev", &va])
                && in_agents(&["link", "set", "lo", "up"])
                && in_agents(&["link", "set", &va, "up"]);
            agents.push((ns, va));
        }
        let network = Network { world, agents };
        let names = names.iter().map(|n| n.to_string()).collect();
        if !made {
            drop(network);
            eprintln!(
                "no network namespaces here (root: {root}): the hosts share 127.0.0.1, plain TCP"
            );
            return Hosts {
                namespaces: None,
                world_ip: "127.0.0.1".into(),
                names,
                certs: None,
                _dir: dir,
            };
        }
        let certs = Certificates::make(dir.path(), &world_ip, &names);
        Hosts {
            namespaces: Some(network),
            world_ip,
            names,
            certs: Some(certs),
            _dir: dir,
        }
    }

    fn port(&self) -> u16 {
        if self.namespaces.is_some() {
            PORT
        } else {
            std::net::TcpListener::bind("127.0.0.1:0")
                .unwrap()
                .local_addr()
                .unwrap()
                .port()
        }
    }

    fn endpoint(&self, port: u16) -> String {
        let scheme = if self.namespaces.is_some() {
            "tls"
        } else {
            "tcp"
        };
        format!("{scheme}/{}:{port}", self.world_ip)
    }

    fn listen(&self, port: u16) -> String {
        self.endpoint(port)
    }

    /// The agent host a relay called `host` runs on (the first, for a name not given).
    fn host_of(&self, host: &str) -> usize {
        self.names.iter().position(|n| n == host).unwrap_or(0)
    }

    /// `program` on the world's host (`agents`: false) or the (first) agents' host.
    fn on_host(&self, agents: bool, program: &Path) -> Command {
        self.on(agents.then_some(0), program)
    }

    /// `program` on the world's host (`None`) or agent host `host`.
    fn on(&self, host: Option<usize>, program: &Path) -> Command {
        match &self.namespaces {
            Some(net) => {
                let ns = host.map_or(&net.world, |i| &net.agents[i].0);
                let mut c = Command::new("ip");
                c.args(["netns", "exec", ns]).arg(program);
                c
            }
            None => Command::new(program),
        }
    }

    /// `cogswarm ARGS` on the world's host (`agents`: false) or the agents' host.
    fn cogswarm(&self, agents: bool, args: &[String]) -> Command {
        self.cogswarm_on(agents.then_some(0), args)
    }

    /// `cogswarm ARGS` on the world's host (`None`) or agent host `host`.
    fn cogswarm_on(&self, host: Option<usize>, args: &[String]) -> Command {
        let mut command = self.on(host, &binary("cogswarm"));
        command
            .args(args)
            .env("COGSWARM_LOG", "warn")
            .env("COGSWARM_RUN_SECRET", SECRET)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        command
    }

    /// The TLS flags of the world (`agents`: false) or of an agent.
    fn tls(&self, agents: bool) -> Vec<String> {
        match &self.certs {
            Some(c) => c.flags(if agents { "agent" } else { "world" }),
            None => Vec::new(),
        }
    }

    /// Cuts the (first) agents' host off the network (its end of the veth down).
    fn cut(&self) -> bool {
        match &self.namespaces {
            Some(net) => sh(
                "ip",
                &[
                    "-n",
                    &net.agents[0].0,
                    "link",
                    "set",
                    &net.agents[0].1,
                    "down",
                ],
            ),
            None => false,
        }
    }

    /// Kills every process of agent host `host` at once (SIGKILL), as a host loses its power;
    /// returns how many there were (`None` without namespaces).
    fn kill_host(&self, host: usize) -> Option<usize> {
        let net = self.namespaces.as_ref()?;
        let out = Command::new("ip")
            .args(["netns", "pids", &net.agents[host].0])
            .output()
            .ok()?;
        let pids: Vec<i32> = String::from_utf8_lossy(&out.stdout)
            .split_whitespace()
            .filter_map(|p| p.parse().ok())
            .collect();
        for &pid in &pids {
            // SAFETY: killing a process of this test's own namespace.
            unsafe { libc::kill(pid, libc::SIGKILL) };
        }
        Some(pids.len())
    }
}

impl Drop for Network {
    fn drop(&mut self) {
        for (ns, _) in &self.agents {
            let _ = sh("ip", &["netns", "del", ns]);
        }
        let _ = sh("ip", &["netns", "del", &self.world]);
    }
}

/// A test CA, the world's certificate (for its veth address), an agent's, and a rogue agent's
/// signed by another CA.
struct Certificates {
    dir: PathBuf,
}

impl Certificates {
    fn make(dir: &Path, world_ip: &str, hosts: &[String]) -> Certificates {
        let run = |args: &[&str]| {
            let out = Command::new("openssl")
                .args(args)
                .current_dir(dir)
                .output()
                .expect("openssl runs");
            assert!(
                out.status.success(),
                "openssl {args:?}: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        };
        let ec = [
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
        ];
        for ca in ["ca", "rogue-ca"] {
            let mut args = strings(&["req", "-x509"]);
            args.extend(strings(&ec));
            args.extend([
                "-keyout".to_string(),
                format!("{ca}.key"),
                "-out".to_string(),
                format!("{ca}.pem"),
                "-days".to_string(),
                "2".to_string(),
                "-subj".to_string(),
                format!("/CN=cogswarm test {ca}"),
            ]);
            run(&args.iter().map(String::as_str).collect::<Vec<_>>());
        }
        let mut names = vec![
            ("world", "ca", format!("IP:{world_ip},IP:127.0.0.1")),
            ("rogue", "rogue-ca", "DNS:agent".to_string()),
        ];
        for host in ["agent", "hostb", "hostc"]
            .into_iter()
            .chain(hosts.iter().map(String::as_str))
        {
            if !names.iter().any(|(n, _, _)| *n == host) {
                names.push((host, "ca", format!("DNS:{host}")));
            }
        }
        for (name, ca, san) in names {
            let mut args = strings(&["req"]);
            args.extend(strings(&ec));
            args.extend([
                "-keyout".to_string(),
                format!("{name}.key"),
                "-out".to_string(),
                format!("{name}.csr"),
                "-subj".to_string(),
                format!("/CN={name}"),
            ]);
            run(&args.iter().map(String::as_str).collect::<Vec<_>>());
            std::fs::write(
                dir.join(format!("{name}.ext")),
                format!("subjectAltName={san}\n"),
            )
            .unwrap();
            run(&[
                "x509",
                "-req",
                "-in",
                &format!("{name}.csr"),
                "-CA",
                &format!("{ca}.pem"),
                "-CAkey",
                &format!("{ca}.key"),
                "-CAcreateserial",
                "-out",
                &format!("{name}.pem"),
                "-days",
                "2",
                "-extfile",
                &format!("{name}.ext"),
            ]);
        }
        Certificates {
            dir: dir.to_path_buf(),
        }
    }

    /// `--tls-ca --tls-cert --tls-key` of `name` (`world`, `agent`, `hostb`, `hostc`, `rogue`).
    fn flags(&self, name: &str) -> Vec<String> {
        let ca = if name == "rogue" { "rogue-ca" } else { "ca" };
        let p = |f: String| self.dir.join(f).display().to_string();
        vec![
            "--tls-ca".into(),
            p(format!("{ca}.pem")),
            "--tls-cert".into(),
            p(format!("{name}.pem")),
            "--tls-key".into(),
            p(format!("{name}.key")),
        ]
    }
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

/// `cogswarm run` on the world's host with robots `remote` left to remote agents.
fn start_run(hosts: &Hosts, out: &Path, run_id: &str, port: u16, extra: &[&str]) -> Reaped {
    let mut args = strings(&["run", "--quiet", "--run-id", run_id, "--out"]);
    args.push(out.display().to_string());
    args.extend(["--listen".into(), hosts.listen(port)]);
    args.extend(hosts.tls(false));
    args.extend(strings(extra));
    Reaped(
        hosts
            .cogswarm(false, &args)
            .spawn()
            .expect("cogswarm run starts"),
    )
}

/// `cogswarm agents` on the agents' host for `robots`, as the host named `agent` (with the
/// `agent` certificate).
fn start_agents(hosts: &Hosts, dir: &Path, run_id: &str, port: u16, robots: &str) -> Reaped {
    start_relay(hosts, dir, run_id, port, robots, "agent", hosts.tls(true))
}

/// `cogswarm agents` on the agents' host for `robots` as host `host`, with the TLS flags `tls`;
/// its agents' logs and checkpoints under `dir`/`host`-logs and `dir`/`host`-checkpoints.
fn start_relay(
    hosts: &Hosts,
    dir: &Path,
    run_id: &str,
    port: u16,
    robots: &str,
    host: &str,
    tls: Vec<String>,
) -> Reaped {
    Reaped(
        relay_command(hosts, dir, run_id, port, robots, host, tls)
            .args(["--connect-timeout-s", "20"])
            .spawn()
            .expect("cogswarm agents starts"),
    )
}

fn relay_command(
    hosts: &Hosts,
    dir: &Path,
    run_id: &str,
    port: u16,
    robots: &str,
    host: &str,
    tls: Vec<String>,
) -> Command {
    let mut args = strings(&[
        "agents",
        "--run-id",
        run_id,
        "--robots",
        robots,
        "--host",
        host,
        "--connect",
    ]);
    args.push(hosts.endpoint(port));
    args.extend(tls);
    args.extend([
        "--log-dir".into(),
        dir.join(format!("{host}-logs")).display().to_string(),
    ]);
    args.extend([
        "--checkpoint-dir".into(),
        dir.join(format!("{host}-checkpoints"))
            .display()
            .to_string(),
    ]);
    let mut c = hosts.cogswarm_on(Some(hosts.host_of(host)), &args);
    // Each agent's log says when it joined; the relay's, what it ignored.
    c.env("COGSWARM_LOG", "warn,link::agent=info");
    c
}

/// The shared-memory files of iceoryx2 and Zenoh in /dev/shm.
fn shm_files() -> std::collections::BTreeSet<String> {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.flatten()
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with("csw") || n.ends_with(".zenoh"))
                .collect()
        })
        .unwrap_or_default()
}

fn finish(run: &mut Reaped, within: Duration) -> (std::process::ExitStatus, String) {
    let status = wait_exit(&mut run.0, within);
    let mut stderr = String::new();
    if let Some(mut e) = run.0.stderr.take() {
        use std::io::Read;
        let _ = e.read_to_string(&mut stderr);
    }
    (status, stderr)
}

/// Runs 20 robots for `steps` (seed 11) with robots 10-19 on the agents' host, with
/// `zenoh-rogue` beside them if `rogue`; checks that the results are the in-process engine's
/// (summary field for field, `robots.csv` and `modes.csv` byte for byte) and returns the run's
/// `transport.json`, what the rogue said it sent, the relay's stderr and the test's folder (the
/// agents' logs are in its `agent-logs`).
fn remote_run_equals_inproc(
    name: &str,
    steps: &str,
    rogue: bool,
) -> (
    serde_json::Value,
    Option<serde_json::Value>,
    String,
    tempfile::TempDir,
) {
    let (transport, sent, mut relays, dir) = split_run_equals_inproc(
        name,
        &["--steps", steps, "--seed", "11"],
        rogue,
        &[("10-19", "agent")],
        false,
    );
    (transport, sent, relays.remove(0), dir)
}

/// Runs 20 robots with `settings` (`--steps`, `--seed`, faults) and each range of `split` served
/// by the relay of its host (`--remote RANGE@HOST` when `named`, else `--remote RANGE`), and
/// `zenoh-rogue` beside the first if `rogue`; checks the results against the in-process
/// engine's, and that neither the world nor a relay left shared memory behind.
fn split_run_equals_inproc(
    name: &str,
    settings: &[&str],
    rogue: bool,
    split: &[(&str, &str)],
    named: bool,
) -> (
    serde_json::Value,
    Option<serde_json::Value>,
    Vec<String>,
    tempfile::TempDir,
) {
    let hosts = Hosts::new();
    let dir = temp_dir();
    let run_id = format!("t-remote-{name}-{}", std::process::id());
    let port = hosts.port();
    let common = [&["--robots", "20"][..], settings].concat();
    let out = dir.path().join("remote");
    let shm_before = shm_files();
    let remote: Vec<String> = split
        .iter()
        .map(|(range, host)| {
            if named {
                format!("{range}@{host}")
            } else {
                range.to_string()
            }
        })
        .collect();
    let mut extra: Vec<&str> = Vec::new();
    for r in &remote {
        extra.extend(["--remote", r.as_str()]);
    }
    extra.extend(&common);
    let mut run = start_run(&hosts, &out, &run_id, port, &extra);
    let mut relays: Vec<Reaped> = split
        .iter()
        .map(|(range, host)| {
            let tls = match &hosts.certs {
                Some(c) => c.flags(host),
                None => Vec::new(),
            };
            start_relay(&hosts, dir.path(), &run_id, port, range, host, tls)
        })
        .collect();
    let first_robot = split[0].0.split(['-', ',']).next().unwrap().to_string();
    let rogue = rogue.then(|| start_rogue(&hosts, &run_id, split[0].1, &first_robot, port));
    let (status, stderr) = finish(&mut run, Duration::from_secs(120));
    assert!(status.success(), "cogswarm run --remote failed: {stderr}");
    let mut relay_logs = Vec::new();
    for relay in &mut relays {
        let (status, stderr) = finish(relay, Duration::from_secs(30));
        assert!(status.success(), "cogswarm agents failed: {stderr}");
        relay_logs.push(stderr);
    }
    let sent = rogue.map(rogue_sent);

    let inproc = run_ok(
        &dir.path().join("inproc"),
        &[&["--engine", "inproc"][..], &common].concat(),
    );
    let remote = read_json(&out.join("summary.json"));
    assert_eq!(remote["engine"], "process");
    assert_eq!(comparable(remote), comparable(inproc));
    for file in ["robots.csv", "modes.csv"] {
        assert_eq!(
            std::fs::read(out.join(file)).unwrap(),
            std::fs::read(dir.path().join("inproc").join(file)).unwrap(),
            "{file} differs from the in-process engine's"
        );
    }
    // Nothing of this run's, world or relays, is left in /dev/shm (other tests' files may come
    // and go meanwhile: only the new ones of this run's keys, and any Zenoh segment, count).
    let mut keys = vec![link::run::shm_prefix(&run_id)];
    for (_, host) in split {
        keys.push(link::run::shm_prefix(&link::hosts::local_run_id(
            &run_id, host,
        )));
    }
    let left: Vec<String> = shm_files()
        .difference(&shm_before)
        .filter(|f| f.ends_with(".zenoh") || keys.iter().any(|k| f.starts_with(k.as_str())))
        .cloned()
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    let transport = read_json(&out.join("transport.json"));
    eprintln!("transport.json: {transport}");
    (transport, sent, relay_logs, dir)
}

#[test]
fn remote_agents_on_another_host_give_the_in_process_summary_field_for_field() {
    remote_run_equals_inproc("eq", "800", false);
}

/// `zenoh-rogue` on the agents' host, with the agents' certificate but not the secret: answers
/// with a command for `robot` in the name of `host`'s relay, frames to that relay.
fn start_rogue(hosts: &Hosts, run_id: &str, host: &str, robot: &str, port: u16) -> Child {
    let mut rogue = hosts.on_host(true, &binary("zenoh-rogue"));
    rogue
        .args([run_id, host, robot, &hosts.endpoint(port)])
        .args(hosts.tls(true))
        .args(["--for-s", "120"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    rogue.spawn().expect("zenoh-rogue starts")
}

/// What `zenoh-rogue` said it sent, once it ended.
fn rogue_sent(rogue: Child) -> serde_json::Value {
    let rogue = rogue.wait_with_output().expect("zenoh-rogue ends");
    assert!(
        rogue.status.success(),
        "zenoh-rogue failed: {}",
        String::from_utf8_lossy(&rogue.stderr)
    );
    let sent = serde_json::from_str(String::from_utf8_lossy(&rogue.stdout).trim())
        .expect("the rogue's count");
    eprintln!("zenoh-rogue sent {sent}");
    sent
}

/// A party inside the run's network (on the agents' host, with the agents' certificate) but
/// without the secret reads the relay's node (from its liveliness token) and the ticks (from the
/// host's frames), and every tick sends the world an answers frame in the relay's name with a
/// command for robot 10 (bare and with a made-up seal), and the relay a made-up frame and a
/// replayed one. The world takes no command (each is counted), no forged frame reaches the relay
/// (the world's access control refuses them on arrival), and the run is the in-process engine's,
/// field for field.
#[test]
fn a_party_with_the_certificate_but_not_the_secret_can_neither_drive_nor_mislead_a_robot() {
    // Long enough for the rogue to see tens of ticks once it found the relay (a run of 1500
    // ticks through a relay was over after 9 of them in a fresh-clone CI run).
    let (transport, sent, relay_log, dir) = remote_run_equals_inproc("rogue", "6000", true);
    let sent = sent.expect("the rogue ran");
    assert!(sent["commands"].as_u64().unwrap() >= 20, "{sent}");
    assert!(sent["replays"].as_u64().unwrap() >= 10, "{sent}");
    // Each tick's two forged commands: the bare one is malformed (it has no seal at all), the
    // one with a made-up seal is unsealed.
    let dropped = &transport["dropped"];
    assert!(dropped["unsealed"].as_u64().unwrap() >= 10, "{dropped}");
    assert!(dropped["malformed"].as_u64().unwrap() >= 10, "{dropped}");
    let log = std::fs::read_to_string(dir.path().join("agent-logs/robot-13.log")).unwrap();
    assert!(log.contains("joined"), "{log}");
    assert!(
        !relay_log.contains("ignored"),
        "a forged frame reached the relay: {relay_log}"
    );
}

/// Two agent hosts, each named for the robots given to it (`--remote 0-4@hostb --remote
/// 10-14@hostc`), each relay with its own certificate: the run equals the in-process run.
#[test]
fn two_agent_hosts_give_the_in_process_results() {
    split_run_equals_inproc(
        "two",
        &["--steps", "600", "--seed", "11"],
        false,
        &[("0-4", "hostb"), ("10-14", "hostc")],
        true,
    );
}

/// Robots that die leave the default pose in the world's table of published poses; a host's
/// table must hold the same in their slots (it once filed that pose, whose `robot_id` is 0, in
/// robot 0's slot, and a long run of 60 robots diverged where robot 0 was imitated as a robot
/// died): eight robots killed in 300 ticks and one hung past its bound, every robot on one
/// host, equal the in-process run, and the relay exits 0 (the plan ended them).
#[test]
fn dead_robots_leave_the_same_poses_on_an_agent_host_as_in_process() {
    split_run_equals_inproc(
        "dead",
        &[
            "--steps",
            "400",
            "--seed",
            "2",
            "--kill",
            "3@300",
            "--kill",
            "5@310",
            "--kill",
            "7@320",
            "--kill",
            "9@330",
            "--kill",
            "11@340",
            "--kill",
            "13@350",
            "--kill",
            "15@360",
            "--kill",
            "17@370",
            "--hang",
            "12@100:60",
        ],
        false,
        &[("0-19", "agent")],
        false,
    );
}

/// A host that asks for robots given to another host is refused, naming the host they are given
/// to, and the hosts they are given to serve them.
#[test]
fn a_host_asking_for_another_hosts_robots_is_refused() {
    let hosts = Hosts::new();
    let dir = temp_dir();
    let run_id = format!("t-remote-other-{}", std::process::id());
    let port = hosts.port();
    let out = dir.path().join("run");
    let mut run = start_run(
        &hosts,
        &out,
        &run_id,
        port,
        &[
            "--remote",
            "2-3@hostb",
            "--remote",
            "1@hostc",
            "--robots",
            "4",
            "--steps",
            "300",
        ],
    );
    let tls = |name: &str| hosts.certs.as_ref().map_or(Vec::new(), |c| c.flags(name));
    // A relay for robots 2-3 as `host` with `cert`'s certificate, refused (exit 2): its stderr.
    let refused = |host: &str, cert: &str| {
        let relay = relay_command(&hosts, dir.path(), &run_id, port, "2-3", host, tls(cert))
            .args(["--connect-timeout-s", "20"])
            .output()
            .expect("cogswarm agents runs");
        let stderr = String::from_utf8_lossy(&relay.stderr).into_owned();
        assert_eq!(relay.status.code(), Some(2), "{stderr}");
        stderr
    };
    let stderr = refused("hostc", "hostc");
    assert!(stderr.contains("given to host \"hostb\""), "{stderr}");
    if hosts.certs.is_some() {
        // Over TLS a relay calling itself hostb with hostc's certificate is refused: the
        // certificate names the host, not the relay's flag.
        let stderr = refused("hostb", "hostc");
        assert!(
            stderr.contains("names [\"hostc\"], not \"hostb\""),
            "{stderr}"
        );
    }
    // The right hosts serve them, and the run completes.
    let mut c = start_relay(
        &hosts,
        dir.path(),
        &run_id,
        port,
        "1",
        "hostc",
        tls("hostc"),
    );
    let mut right = start_relay(
        &hosts,
        dir.path(),
        &run_id,
        port,
        "2-3",
        "hostb",
        tls("hostb"),
    );
    let (status, stderr) = finish(&mut run, Duration::from_secs(60));
    assert!(status.success(), "cogswarm run failed: {stderr}");
    for relay in [&mut right, &mut c] {
        let (status, stderr) = finish(relay, Duration::from_secs(30));
        assert!(status.success(), "cogswarm agents failed: {stderr}");
    }
}

/// The pid of the remote agent of `robot` among the children of `cogswarm agents` `parent`.
fn remote_agent_pid(parent: u32, robot: u32) -> Option<u32> {
    tests::children_of_orchestrator(parent)
        .into_iter()
        .map(|(pid, _)| pid)
        .find(|&pid| tests::runs_with_id(pid, robot))
}

#[test]
fn a_killed_remote_agent_is_seen_dead_and_restarted_on_its_host() {
    let hosts = Hosts::new();
    let dir = temp_dir();
    let run_id = format!("t-remote-kill-{}", std::process::id());
    let port = hosts.port();
    let out = dir.path().join("run");
    let mut run = start_run(
        &hosts,
        &out,
        &run_id,
        port,
        &[
            "--remote",
            "4-7",
            "--robots",
            "8",
            "--steps",
            "3000",
            "--deadline-ms",
            "300",
            "--restart",
            "on-failure",
            "--checkpoint-every",
            "100",
        ],
    );
    let mut agents = start_agents(&hosts, dir.path(), &run_id, port, "4-7");
    let parent = agents.0.id();
    let checkpoint = dir.path().join("agent-checkpoints/robot-6.ckpt");
    assert!(
        eventually(Duration::from_secs(60), || checkpoint.exists()),
        "robot 6's first checkpoint"
    );
    let victim = remote_agent_pid(parent, 6).expect("robot 6's agent runs");
    // SAFETY: killing a process of this test's run.
    assert_eq!(unsafe { libc::kill(victim as i32, libc::SIGKILL) }, 0);
    assert!(
        eventually(Duration::from_secs(20), || remote_agent_pid(parent, 6)
            .is_some_and(|p| p != victim)),
        "its relay starts robot 6 again when the world asks"
    );
    let (status, stderr) = finish(&mut run, Duration::from_secs(180));
    assert!(status.success(), "cogswarm run failed: {stderr}");
    let (status, stdout_err) = finish(&mut agents, Duration::from_secs(30));
    assert!(status.success(), "cogswarm agents failed: {stdout_err}");
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["complete"], true);
    assert_eq!(
        summary["faults"]["unplanned_losses"], 1,
        "{}",
        summary["faults"]
    );
    // The world's requests about the lost remote agents were answered, none refused as off-plan.
    let dropped = &read_json(&out.join("transport.json"))["dropped"];
    assert_eq!(dropped["off_plan_requests"], 0, "{dropped}");
    let records = read_json(&out.join("faults.json"))["faults"].clone();
    let records = records.as_array().unwrap();
    let crash = records
        .iter()
        .find(|r| r["kind"] == "crash" && r["robot"] == 6)
        .unwrap_or_else(|| panic!("no crash of robot 6 in {records:?}"));
    let detected = crash["wall"]["detection_ms"].as_f64().unwrap_or(f64::NAN);
    eprintln!("a killed remote agent was seen dead after {detected:.0} ms");
    assert!(
        records
            .iter()
            .any(|r| r["kind"] == "restart" && r["robot"] == 6 && r["outcome"] == "restarted"),
        "robot 6 restarted and rejoined: {records:?}"
    );
}

#[test]
fn a_remote_host_cut_off_ends_in_crashed_robots_and_a_complete_run() {
    let hosts = Hosts::new();
    if hosts.namespaces.is_none() {
        eprintln!("skipped: cutting a host off needs network namespaces (root and `ip netns`)");
        return;
    }
    let dir = temp_dir();
    let run_id = format!("t-remote-cut-{}", std::process::id());
    let port = hosts.port();
    let out = dir.path().join("run");
    // Long enough that the run is still ticking when the link goes down (the 3 local robots
    // then finish it alone, quickly).
    let steps = 15000;
    let mut run = start_run(
        &hosts,
        &out,
        &run_id,
        port,
        &[
            "--remote",
            "3-5",
            "--robots",
            "6",
            "--steps",
            &steps.to_string(),
            "--deadline-ms",
            "200",
            "--restart",
            "never",
            "--lease-ms",
            "1000",
        ],
    );
    let mut agents = start_agents(&hosts, dir.path(), &run_id, port, "3-5");
    // Cut once the run is ticking: a remote agent's first tick comes once the world admitted
    // every agent (its log says so).
    let ticking = |k: u32| {
        std::fs::read_to_string(dir.path().join(format!("agent-logs/robot-{k}.log")))
            .is_ok_and(|log| log.contains("the first tick"))
    };
    assert!(
        eventually(Duration::from_secs(60), || (3..6).all(ticking)),
        "the remote agents tick"
    );
    std::thread::sleep(Duration::from_millis(500));
    let cut_at = Instant::now();
    assert!(hosts.cut(), "the agents' link goes down");
    let (status, stderr) = finish(&mut run, Duration::from_secs(120));
    eprintln!(
        "the run ended {:.1} s after the cut",
        cut_at.elapsed().as_secs_f64()
    );
    assert!(status.success(), "cogswarm run failed: {stderr}");
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["complete"], true, "the run reached its last tick");
    assert_eq!(
        summary["faults"]["unplanned_losses"], 3,
        "{}",
        summary["faults"]
    );
    // The world's requests about the lost remote agents were answered, none refused as off-plan.
    let dropped = &read_json(&out.join("transport.json"))["dropped"];
    assert_eq!(dropped["off_plan_requests"], 0, "{dropped}");
    let robots = summary["robots_detail"].as_array().unwrap();
    for (k, r) in robots.iter().enumerate().skip(3) {
        assert_eq!(r["fate"], "crashed", "remote robot {k} crashed: {r}");
    }
    // The relay on the cut host finds the world gone when its lease expires, and ends its
    // agents. Not waited for here (the guard kills and reaps it).
    let ended = eventually(Duration::from_secs(5), || {
        agents.0.try_wait().ok().flatten().is_some()
    });
    eprintln!("cogswarm agents on the cut host ended within 5 s of the run: {ended}");
}

/// Faults planned for remote robots are carried out by their host's relay, not refused: a kill
/// restarted from the host's checkpoint, a long hang declared, killed and restarted, a short one
/// that goes on. The run's results and fault records are the in-process engine's.
#[test]
fn planned_faults_on_remote_robots_are_carried_out_by_their_relay_as_in_process() {
    let hosts = Hosts::new();
    let dir = temp_dir();
    let run_id = format!("t-remote-plan-{}", std::process::id());
    let port = hosts.port();
    let out = dir.path().join("remote");
    let plan = [
        "--robots",
        "10",
        "--steps",
        "1500",
        "--seed",
        "7",
        "--kill",
        "5@200",
        "--hang",
        "7@300:50",
        "--hang",
        "8@250:2",
        "--restart",
        "on-failure",
        "--backoff-ticks",
        "20",
        "--checkpoint-every",
        "100",
    ];
    let mut run = start_run(
        &hosts,
        &out,
        &run_id,
        port,
        &[&["--remote", "4-9"][..], &plan].concat(),
    );
    let mut relay = start_agents(&hosts, dir.path(), &run_id, port, "4-9");
    let (status, stderr) = finish(&mut run, Duration::from_secs(180));
    assert!(status.success(), "cogswarm run failed: {stderr}");
    let (status, stderr) = finish(&mut relay, Duration::from_secs(30));
    assert!(status.success(), "cogswarm agents failed: {stderr}");
    let inproc = run_ok(
        &dir.path().join("inproc"),
        &[&plan[..], &["--engine", "inproc"]].concat(),
    );
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(
        summary["faults"]["unplanned_losses"], 0,
        "{}",
        summary["faults"]
    );
    assert_eq!(
        summary["robots_detail"][5]["restarts"], 1,
        "{}",
        summary["robots_detail"][5]
    );
    assert_eq!(
        summary["robots_detail"][7]["restarts"], 1,
        "{}",
        summary["robots_detail"][7]
    );
    assert_eq!(comparable(summary), comparable(inproc));
    assert_eq!(
        fault_records(&out),
        fault_records(&dir.path().join("inproc"))
    );
    for file in ["robots.csv", "modes.csv"] {
        assert_eq!(
            std::fs::read(out.join(file)).unwrap(),
            std::fs::read(dir.path().join("inproc").join(file)).unwrap(),
            "{file} differs from the in-process engine's"
        );
    }
    let dropped = &read_json(&out.join("transport.json"))["dropped"];
    assert_eq!(dropped["off_plan_requests"], 0, "{dropped}");
}

/// The world's host and four agent hosts of 50 robots each (`--remote 50-99@h1` and so on, 50
/// robots on the world's host): the run equals the in-process run. Then the same swarm again with
/// one host killed mid-run, every process of it at once: its robots crash when its lease runs
/// out, the other hosts' robots go on, and the run completes.
#[test]
fn four_agent_hosts_of_fifty_equal_the_in_process_run_and_outlive_a_killed_host() {
    let names = ["h1", "h2", "h3", "h4"];
    let hosts = Hosts::with_agent_hosts(&names);
    let dir = temp_dir();
    let port = hosts.port();
    let ranges: Vec<(u32, u32)> = (0..4).map(|i| (50 + 50 * i, 99 + 50 * i)).collect();
    let mut remote: Vec<String> = Vec::new();
    for ((first, last), host) in ranges.iter().zip(names) {
        remote.extend(["--remote".into(), format!("{first}-{last}@{host}")]);
    }
    let shm_before = shm_files();
    let swarm = |name: &str, steps: &str, extra: &[&str]| {
        let run_id = format!("t-remote-four-{name}-{}", std::process::id());
        let out = dir.path().join(name);
        let mut args: Vec<&str> = remote.iter().map(String::as_str).collect();
        args.extend(["--robots", "250", "--seed", "5", "--steps", steps]);
        args.extend(extra);
        let run = start_run(&hosts, &out, &run_id, port, &args);
        let relays: Vec<Reaped> = ranges
            .iter()
            .zip(names)
            .map(|((first, last), host)| {
                let tls = hosts.certs.as_ref().map_or(Vec::new(), |c| c.flags(host));
                let logs = dir.path().join(name);
                std::fs::create_dir_all(&logs).unwrap();
                start_relay(
                    &hosts,
                    &logs,
                    &run_id,
                    port,
                    &format!("{first}-{last}"),
                    host,
                    tls,
                )
            })
            .collect();
        (run, relays, out, run_id)
    };

    // Undisturbed: the in-process run's results, field for field and byte for byte.
    let (mut run, mut relays, out, _) = swarm("equal", "300", &[]);
    let (status, stderr) = finish(&mut run, Duration::from_secs(180));
    assert!(
        status.success(),
        "cogswarm run over four hosts failed: {stderr}"
    );
    for relay in &mut relays {
        let (status, stderr) = finish(relay, Duration::from_secs(30));
        assert!(status.success(), "cogswarm agents failed: {stderr}");
    }
    let inproc = run_ok(
        &dir.path().join("inproc"),
        &[
            "--engine", "inproc", "--robots", "250", "--seed", "5", "--steps", "300",
        ],
    );
    assert_eq!(
        comparable(read_json(&out.join("summary.json"))),
        comparable(inproc)
    );
    for file in ["robots.csv", "modes.csv"] {
        assert_eq!(
            std::fs::read(out.join(file)).unwrap(),
            std::fs::read(dir.path().join("inproc").join(file)).unwrap(),
            "{file} over four hosts differs from the in-process engine's"
        );
    }

    // Host h3 (robots 150-199) killed once every agent has joined and the run ticks.
    if hosts.namespaces.is_none() {
        eprintln!("skipped the killed host: it needs network namespaces (root and `ip netns`)");
        return;
    }
    let (mut run, mut relays, out, run_id) = swarm(
        "killed",
        "6000",
        &[
            "--restart",
            "never",
            "--lease-ms",
            "1000",
            "--deadline-ms",
            "200",
        ],
    );
    // An agent's first tick comes once the world admitted every agent: the host is killed in
    // the run, not in its admission (which would wait out the admission bound).
    let ticking = |k: u32| {
        let host = names[(k as usize - 50) / 50];
        let log = dir.path().join(format!("killed/{host}-logs/robot-{k}.log"));
        std::fs::read_to_string(log).is_ok_and(|log| log.contains("the first tick"))
    };
    assert!(
        eventually(Duration::from_secs(90), || (50..250).all(ticking)),
        "the agents of the four hosts tick"
    );
    std::thread::sleep(Duration::from_millis(500));
    let killed = hosts.kill_host(2).expect("namespaces");
    eprintln!("killed host h3: {killed} processes");
    assert!(
        killed > 50,
        "the relay and its 50 agents were killed: {killed}"
    );
    let (status, stderr) = finish(&mut run, Duration::from_secs(240));
    assert!(
        status.success(),
        "cogswarm run with a killed host failed: {stderr}"
    );
    for (i, relay) in relays.iter_mut().enumerate().filter(|(i, _)| *i != 2) {
        let (status, stderr) = finish(relay, Duration::from_secs(30));
        assert!(
            status.success(),
            "cogswarm agents on h{} failed: {stderr}",
            i + 1
        );
    }
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["complete"], true, "the run reached its last tick");
    assert_eq!(
        summary["faults"]["unplanned_losses"], 50,
        "{}",
        summary["faults"]
    );
    for (k, r) in summary["robots_detail"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
    {
        let on_killed_host = (150..200).contains(&k);
        assert_eq!(r["fate"] == "crashed", on_killed_host, "robot {k}: {r}");
    }
    let dropped = &read_json(&out.join("transport.json"))["dropped"];
    assert_eq!(dropped["off_plan_requests"], 0, "{dropped}");
    // Nothing of Zenoh's is left in /dev/shm. The killed host's own iceoryx2 files are its to
    // clean when it is back (the namespaces here share one /dev/shm): `cogswarm clean` there.
    let left: Vec<String> = shm_files()
        .difference(&shm_before)
        .filter(|f| f.ends_with(".zenoh"))
        .cloned()
        .collect();
    assert!(left.is_empty(), "left in /dev/shm: {left:?}");
    let h3 = link::hosts::local_run_id(&run_id, "h3");
    let clean = hosts
        .cogswarm_on(Some(2), &strings(&["clean"]))
        .output()
        .expect("cogswarm clean runs");
    assert!(
        clean.status.success(),
        "{}",
        String::from_utf8_lossy(&clean.stderr)
    );
    assert_eq!(
        link::run::run_leftovers(&h3),
        Vec::<PathBuf>::new(),
        "after `cogswarm clean` on h3: {}{}",
        String::from_utf8_lossy(&clean.stdout),
        String::from_utf8_lossy(&clean.stderr)
    );
}

/// A relay without the right certificate never reaches the world, and one without any is
/// refused before it sends anything; the world is not disturbed and the right relay serves the
/// robot. A relay with the wrong secret is refused, and since nobody else can serve its robots,
/// the world fails admission at once (not after the admission bound), naming them.
#[test]
fn a_host_without_the_certificate_or_the_secret_is_refused() {
    let hosts = Hosts::new();
    let dir = temp_dir();
    let run_id = format!("t-remote-refuse-{}", std::process::id());
    let port = hosts.port();
    let out = dir.path().join("run");
    let mut run = start_run(
        &hosts,
        &out,
        &run_id,
        port,
        &["--remote", "1", "--robots", "2", "--steps", "300"],
    );
    let relay = |tls: Vec<String>, secret: &str| {
        let mut c = relay_command(&hosts, dir.path(), &run_id, port, "1", "agent", tls);
        c.args(["--connect-timeout-s", "6"]);
        c.env("COGSWARM_RUN_SECRET", secret);
        c.output().expect("cogswarm agents runs")
    };
    if let Some(certs) = &hosts.certs {
        // A certificate of another CA: the TLS handshake fails, the join is never heard.
        let rogue = relay(certs.flags("rogue"), SECRET);
        let stderr = String::from_utf8_lossy(&rogue.stderr);
        assert!(!rogue.status.success(), "{stderr}");
        assert!(stderr.contains("cannot reach the world"), "{stderr}");
        // No certificate at all over the network: refused before anything is sent.
        let naked = relay(Vec::new(), SECRET);
        let stderr = String::from_utf8_lossy(&naked.stderr);
        assert!(!naked.status.success(), "{stderr}");
        assert!(stderr.contains("--tls-ca"), "{stderr}");
    }
    // The world was not disturbed: the right relay joins and the run completes.
    let right = relay(hosts.tls(true), SECRET);
    assert!(
        right.status.success(),
        "{}",
        String::from_utf8_lossy(&right.stderr)
    );
    let (status, stderr) = finish(&mut run, Duration::from_secs(60));
    assert!(status.success(), "cogswarm run failed: {stderr}");
    let summary = read_json(&out.join("summary.json"));
    assert_eq!(summary["complete"], true);

    // The wrong secret: the relay is refused (exit 2, naming the secret), and the world fails
    // admission at once.
    let run_id = format!("t-remote-secret-{}", std::process::id());
    let out = dir.path().join("wrong");
    let started = Instant::now();
    let mut run = start_run(
        &hosts,
        &out,
        &run_id,
        port + 1,
        &["--remote", "2-3", "--robots", "4", "--steps", "300"],
    );
    let mut c = relay_command(
        &hosts,
        dir.path(),
        &run_id,
        port + 1,
        "2-3",
        "agent",
        hosts.tls(true),
    );
    c.args(["--connect-timeout-s", "20"]);
    c.env("COGSWARM_RUN_SECRET", "777");
    let wrong = c.output().expect("cogswarm agents runs");
    let stderr = String::from_utf8_lossy(&wrong.stderr);
    assert_eq!(wrong.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("secret does not match"), "{stderr}");
    let (status, stderr) = finish(&mut run, Duration::from_secs(30));
    let took = started.elapsed();
    assert!(
        !status.success(),
        "the run went on without its remote robots"
    );
    // The world says why, naming the robots and the reason.
    let world = std::fs::read_to_string(out.join("logs/world.log")).unwrap_or_default();
    let said = format!("{stderr}{world}");
    assert!(said.contains("robots 2-3"), "{said}");
    assert!(said.contains("secret does not match"), "{said}");
    assert!(
        took < Duration::from_secs(30),
        "admission failed after {took:?}: the admission bound is 60 s"
    );
    eprintln!(
        "a wrong secret failed admission {:.1} s after the start",
        took.as_secs_f64()
    );
}

/// Remote settings that cannot work are refused before anything starts, each naming what is
/// wrong.
#[test]
fn remote_settings_that_cannot_work_are_refused_up_front() {
    let dir = temp_dir();
    let refused = |args: &[&str], secret: bool, expect: &str| {
        let mut c = Command::new(binary("cogswarm"));
        c.args([
            "run",
            "--quiet",
            "--robots",
            "4",
            "--steps",
            "50",
            "--run-id",
            "t-remote-bad",
        ])
        .arg("--out")
        .arg(dir.path().join("never"))
        .args(args)
        .env("COGSWARM_LOG", "warn");
        if secret {
            c.env("COGSWARM_RUN_SECRET", SECRET);
        } else {
            c.env_remove("COGSWARM_RUN_SECRET");
        }
        let out = c.output().expect("cogswarm starts");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} was accepted");
        assert!(stderr.contains(expect), "{args:?}: {stderr}");
    };
    let listen = ["--listen", "tcp/127.0.0.1:1"];
    refused(
        &[&["--remote", "1-2", "--remote", "2"][..], &listen].concat(),
        true,
        "names robot 2 twice",
    );
    refused(
        &[&["--remote", "1"][..], &listen].concat(),
        false,
        "needs COGSWARM_RUN_SECRET",
    );
    refused(
        &["--remote", "1", "--listen", "tcp/10.1.2.3:7447"],
        true,
        "loopback only",
    );
    refused(
        &["--remote", "1", "--listen", "tls/10.1.2.3:7447"],
        true,
        "--tls-ca",
    );
    refused(
        &[&["--remote", "1@Host_B"][..], &listen].concat(),
        true,
        "host name",
    );
    refused(
        &[
            &["--remote", "1", "--set", "faults.kill_world=10"][..],
            &listen,
        ]
        .concat(),
        true,
        "kill_world",
    );
    refused(&["--remote", "9"], true, "--listen");
    assert!(!dir.path().join("never").exists(), "nothing was written");
}
