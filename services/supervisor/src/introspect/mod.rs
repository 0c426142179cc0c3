//! `ins topics`, `ins echo`, `ins hz`, `ins status`: a look at a running system from a shell.
//!
//! Each opens a node of its own in the run's domain (never one that cleans up dead nodes) and
//! subscribers named with [`ins_runtime::ports::TOOL_PORT_PREFIX`], which the publishers never
//! wait for (what does not fit the tool's queue is dropped for it alone, uncounted), so a
//! watched run gives the same `solution.csv` as one that is not watched. Data services are
//! subscribed without their resend history: a tool sees what is published from then on.

pub mod decode;
mod status;

use std::collections::HashMap;
use std::time::{Duration, Instant};

use clap::Args;
use iceoryx2::node::NodeView;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenError;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use ins_messages::layout::Layout;
use ins_messages::topics::*;
use ins_messages::{Order, Stamped, Topic, TopicSpec};
use ins_runtime::Domain;
use serde_json::{Value, json};

use crate::Failure;
use decode::ToJson;
pub use status::{StatusArgs, status};

type Svc = ipc::Service;

/// The options every introspection command takes.
#[derive(Debug, Args)]
pub struct ToolArgs {
    /// Domain of the run to look at (default: `INS_DOMAIN`, else `default`). `ins run` prints
    /// its domain when it starts; `ins run --set runtime.domain=NAME` chooses it.
    #[arg(long, value_name = "NAME")]
    pub domain: Option<String>,
    /// One JSON object per line.
    #[arg(long)]
    pub json: bool,
    /// How long to wait for the run's services to appear [s].
    #[arg(long, value_name = "S", default_value_t = 5.0)]
    pub wait: f64,
}

impl ToolArgs {
    fn domain(&self) -> Result<Domain, String> {
        match &self.domain {
            Some(d) => Domain::new(d).map_err(|e| format!("--domain: {e}")),
            None => Domain::from_env().map_err(|e| format!("INS_DOMAIN: {e}")),
        }
    }
}

/// Options of `ins echo`.
#[derive(Debug, Args)]
pub struct EchoArgs {
    /// The topic, e.g. `navigation/solution` or `ins/v1/navigation/solution`.
    pub topic: String,
    /// Stop after N samples.
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
    #[command(flatten)]
    pub tool: ToolArgs,
}

/// Options of `ins hz`.
#[derive(Debug, Args)]
pub struct HzArgs {
    /// The topic, e.g. `imu/raw`.
    pub topic: String,
    /// Stop after N lines.
    #[arg(long, value_name = "N")]
    pub count: Option<u64>,
    #[command(flatten)]
    pub tool: ToolArgs,
}

/// Options of `ins topics`.
#[derive(Debug, Args)]
pub struct TopicsArgs {
    #[command(flatten)]
    pub tool: ToolArgs,
}

/// A tool's node in a domain.
pub struct Tool {
    node: Node<Svc>,
    domain: Domain,
    wait: Duration,
    opened: Instant,
}

/// The data service of a topic and its wake-up event service.
type Services<T> = (
    PubSubFactory<Svc, [<T as Topic>::Payload], ()>,
    EventFactory<Svc>,
);

impl Tool {
    /// A node named `ins-tool-<what>-<pid>` in the domain; it never cleans up dead nodes.
    pub fn open(args: &ToolArgs, what: &str) -> Result<Tool, String> {
        let domain = args.domain()?;
        let config = domain.iceoryx_config(false);
        let name = format!("ins-tool-{what}-{}", std::process::id());
        let node_name = NodeName::new(&name).map_err(|e| format!("node name {name}: {e:?}"))?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&config)
            .create::<Svc>()
            .map_err(|e| format!("cannot create a node in domain {domain}: {e:?}"))?;
        Ok(Tool {
            node,
            domain,
            wait: Duration::from_secs_f64(args.wait.clamp(0.0, 3600.0)),
            opened: Instant::now(),
        })
    }

    /// Opens a topic's services, waiting up to `--wait` for a run to create them.
    fn open_topic<T: Topic>(&self) -> Result<Services<T>, String> {
        let start = Instant::now();
        loop {
            match self.try_open::<T>()? {
                Some(s) => return Ok(s),
                None if start.elapsed() >= self.wait => {
                    return Err(format!(
                        "no service {} in domain {} (is a run going there? `ins run` prints its \
                         domain when it starts)",
                        T::SPEC.service_name(),
                        self.domain
                    ));
                }
                None => std::thread::sleep(Duration::from_millis(50)),
            }
        }
    }

    /// The topic's services, `None` when no run has created them.
    fn try_open<T: Topic>(&self) -> Result<Option<Services<T>>, String> {
        let spec = T::SPEC;
        let name = spec.service_name();
        let err = |what: &str, e: String| format!("{name} in domain {}: {what}: {e}", self.domain);
        let service_name = ServiceName::new(&name).map_err(|e| err("name", format!("{e:?}")))?;
        let fingerprint = format!("{:016x}", T::Payload::FINGERPRINT);
        let key = AttributeKey::new(ins_runtime::ports::LAYOUT_ATTRIBUTE.as_bytes())
            .map_err(|e| err("attribute", format!("{e:?}")))?;
        let value = AttributeValue::new(fingerprint.as_bytes())
            .map_err(|e| err("attribute", format!("{e:?}")))?;
        let verifier = AttributeVerifier::new()
            .require(&key, &value)
            .map_err(|e| err("attribute", format!("{e:?}")))?;
        let data = match self
            .node
            .service_builder(&service_name)
            .publish_subscribe::<[T::Payload]>()
            .enable_safe_overflow(false)
            .open_with_attributes(&verifier)
        {
            Ok(d) => d,
            Err(PublishSubscribeOpenError::DoesNotExist) => return Ok(None),
            Err(PublishSubscribeOpenError::IncompatibleAttributes)
            | Err(PublishSubscribeOpenError::IncompatibleTypes) => {
                return Err(err(
                    "refused",
                    "the run there was built from another version of ins-messages".into(),
                ));
            }
            Err(e) => return Err(err("cannot open", format!("{e:?}"))),
        };
        let event_name = ServiceName::new(&spec.event_name())
            .map_err(|e| err("event name", format!("{e:?}")))?;
        let event = self
            .node
            .service_builder(&event_name)
            .event()
            .open()
            .map_err(|e| err("wake-up event service", format!("{e:?}")))?;
        Ok(Some((data, event)))
    }

    /// A tool's subscriber: named so publishers never wait for it, with the history of a
    /// control service (the mode or status in force) but none of a data service.
    fn subscriber<T: Topic>(
        &self,
        data: &PubSubFactory<Svc, [T::Payload], ()>,
        what: &str,
    ) -> Result<Subscriber<Svc, [T::Payload], ()>, String> {
        let spec = T::SPEC;
        let buffer = spec.subscriber_buffer.clamp(1, spec.max_subscriber_buffer);
        let history = match spec.order {
            Order::None => spec.history.min(buffer),
            _ => 0,
        };
        let port = format!("{}.{what}", ins_runtime::ports::TOOL_PORT_PREFIX);
        let port_name =
            iceoryx2::port::port_name::PortName::new(&port).map_err(|e| format!("{e:?}"))?;
        data.subscriber_builder()
            .name(&port_name)
            .buffer_size(buffer)
            .history_request(history)
            .create()
            .map_err(|e| format!("{}: cannot subscribe: {e:?}", spec.service_name()))
    }

    /// Names of the live nodes of the domain, by node id.
    fn node_names(&self) -> HashMap<u128, String> {
        let mut names = HashMap::new();
        let _ = Node::<Svc>::list(self.node.config(), |state| {
            if let NodeState::Alive(view) = &state {
                let name = view
                    .details()
                    .as_ref()
                    .map(|d| d.name().as_str().to_string())
                    .unwrap_or_default();
                names.insert(view.id().value(), name);
            }
            CallbackProgression::Continue
        });
        names
    }
}

/// A topic name with or without the `ins/v1/` prefix.
pub fn resolve(topic: &str) -> Result<&'static TopicSpec, String> {
    let t = topic.trim().trim_start_matches('/');
    let prefix = format!("ins/v{}/", ins_messages::PROTOCOL_VERSION);
    let short = t.strip_prefix(&prefix).unwrap_or(t);
    ALL_TOPICS.iter().find(|s| s.topic == short).ok_or_else(|| {
        format!(
            "unknown topic {topic:?}; the topics are: {}",
            ALL_TOPICS
                .iter()
                .map(|s| s.topic)
                .collect::<Vec<_>>()
                .join(", ")
        )
    })
}

/// Something to do with a topic's payload type.
pub trait Visit {
    /// The result.
    type Out;
    /// Does it with topic `T`.
    fn visit<T: Topic>(self) -> Self::Out
    where
        T::Payload: ToJson;
}

/// Calls `v` with the topic type of `spec`.
pub fn dispatch<V: Visit>(spec: &TopicSpec, v: V) -> V::Out {
    macro_rules! by_topic {
        ($($t:ty),*) => {
            $(if spec.topic == <$t as Topic>::SPEC.topic {
                return v.visit::<$t>();
            })*
        };
    }
    by_topic!(
        RawImuTopic,
        CorrectedImuTopic,
        AlignmentTopic,
        AttitudeTopic,
        NavigationTopic,
        HeightAidingTopic,
        GnssTopic,
        AidingCorrectionTopic,
        TruthTopic,
        ModeCommandTopic,
        HeartbeatTopic,
        HealthTopic
    );
    v.visit::<CheckpointTopic>()
}

/// Waits up to `slice` on a wake-up listener; false when a termination was requested.
fn nap(listener: &iceoryx2::port::listener::Listener<Svc>, slice: Duration) -> bool {
    if listener.timed_wait(|_| {}, slice).is_err() {
        return !ins_runtime::clock::termination_requested();
    }
    true
}

/// Whether the topic's publisher has left (the run ended): `seen` is when one was last seen
/// (`None`: not yet). A service that has no publisher for `--wait` from the start is an error.
fn publisher_gone<T: Topic>(
    data: &PubSubFactory<Svc, [T::Payload], ()>,
    seen: &mut Option<Instant>,
    tool: &Tool,
    what: &str,
) -> Result<bool, String> {
    let publishers = data.dynamic_config().number_of_publishers();
    match seen {
        _ if publishers > 0 => {
            *seen = Some(Instant::now());
            Ok(false)
        }
        Some(_) => {
            eprintln!(
                "ins {what}: the publisher of {} left",
                T::SPEC.service_name()
            );
            Ok(true)
        }
        None if tool.opened.elapsed() > tool.wait => Err(format!(
            "{} in domain {} has no publisher (the run there has ended?)",
            T::SPEC.service_name(),
            tool.domain
        )),
        None => Ok(false),
    }
}

/// Prints a JSON value: one line with `--json`, else indented.
fn emit(v: &Value, json_lines: bool) {
    if json_lines {
        println!("{v}");
    } else {
        println!("{}", serde_json::to_string_pretty(v).unwrap_or_default());
    }
}

/// Runs `ins topics`.
pub fn topics(args: TopicsArgs) -> Result<(), Failure> {
    let tool = Tool::open(&args.tool, "topics")?;
    let names = tool.node_names();
    let mut found = 0;
    for spec in ALL_TOPICS {
        struct Describe<'a>(&'a Tool, &'a HashMap<u128, String>);
        impl Visit for Describe<'_> {
            type Out = Result<Option<Value>, String>;
            fn visit<T: Topic>(self) -> Self::Out {
                let Some((data, _)) = self.0.try_open::<T>()? else {
                    return Ok(None);
                };
                let name_of = |id: u128| self.1.get(&id).cloned().unwrap_or_else(|| "?".into());
                let mut publishers = Vec::new();
                data.dynamic_config().list_publishers(|p| {
                    publishers.push(name_of(p.node_id.value()));
                    CallbackProgression::Continue
                });
                let mut subscribers = Vec::new();
                data.dynamic_config().list_subscribers(|s| {
                    let who = name_of(s.node_id.value());
                    let port = s.subscriber_name.as_str();
                    subscribers.push(if port.is_empty() {
                        who
                    } else {
                        format!("{who} ({port})")
                    });
                    CallbackProgression::Continue
                });
                let payload = data
                    .static_config()
                    .message_type_details()
                    .payload
                    .type_name();
                Ok(Some(json!({
                    "service": T::SPEC.service_name(),
                    "payload": payload.to_string(),
                    "payload_size": size_of::<T::Payload>(),
                    "layout": format!("{:016x}", T::Payload::FINGERPRINT),
                    "publishers": publishers,
                    "subscribers": subscribers,
                })))
            }
        }
        let Some(v) = dispatch(spec, Describe(&tool, &names))? else {
            continue;
        };
        found += 1;
        if args.tool.json {
            println!("{v}");
        } else {
            println!(
                "{:<28} {:<24} pub: {}\n{:<53} sub: {}",
                v["service"].as_str().unwrap_or_default(),
                v["payload"].as_str().unwrap_or_default(),
                join(&v["publishers"]),
                "",
                join(&v["subscribers"])
            );
        }
    }
    if found == 0 {
        return Err(format!(
            "no services in domain {} (is a run going there?)",
            tool.domain
        )
        .into());
    }
    Ok(())
}

fn join(list: &Value) -> String {
    let items: Vec<&str> = list
        .as_array()
        .map(|a| a.iter().filter_map(|v| v.as_str()).collect())
        .unwrap_or_default();
    if items.is_empty() {
        "-".into()
    } else {
        items.join(", ")
    }
}

/// Runs `ins echo`.
pub fn echo(args: EchoArgs) -> Result<(), Failure> {
    let spec = resolve(&args.topic)?;
    let tool = Tool::open(&args.tool, "echo")?;
    struct Echo<'a>(&'a Tool, &'a EchoArgs);
    impl Visit for Echo<'_> {
        type Out = Result<(), String>;
        fn visit<T: Topic>(self) -> Self::Out
        where
            T::Payload: ToJson,
        {
            let (tool, args) = (self.0, self.1);
            let (data, event) = tool.open_topic::<T>()?;
            let sub = tool.subscriber::<T>(&data, "echo")?;
            let listener = event
                .listener_builder()
                .create()
                .map_err(|e| format!("wake-up listener: {e:?}"))?;
            let mut shown = 0u64;
            let mut had_publisher = None;
            loop {
                while let Some(s) = sub.receive().map_err(|e| format!("receive: {e:?}"))? {
                    // One sample carries a batch of items (`TopicSpec::batch`).
                    let items: Vec<T::Payload> = s.payload().to_vec();
                    drop(s);
                    for v in items {
                        emit(&v.to_json(), args.tool.json);
                        shown += 1;
                        if args.count.is_some_and(|c| shown >= c) {
                            return Ok(());
                        }
                    }
                }
                if publisher_gone::<T>(&data, &mut had_publisher, tool, "echo")? {
                    return Ok(());
                }
                if !nap(&listener, Duration::from_millis(100)) {
                    return Ok(());
                }
            }
        }
    }
    dispatch(spec, Echo(&tool, &args)).map_err(Failure::from)
}

/// Rate, jitter and gaps of the samples a tool took in one window.
#[derive(Debug, Default)]
pub struct RateWindow {
    first: Option<(u64, u64)>,
    last: Option<(u64, u64)>,
    taken: u64,
    gaps: u64,
    intervals: Vec<f64>,
}

impl RateWindow {
    /// Takes a sample's `stream_seq` and publish time [ns].
    pub fn take(&mut self, stream_seq: u64, publish_ns: u64) {
        if let Some((seq, t)) = self.last {
            if stream_seq == seq + 1 {
                self.intervals
                    .push(publish_ns.saturating_sub(t) as f64 * 1e-9);
            } else if stream_seq > seq + 1 {
                self.gaps += 1;
            }
        }
        self.first.get_or_insert((stream_seq, publish_ns));
        self.last = Some((stream_seq, publish_ns));
        self.taken += 1;
    }

    /// The window's figures: `rate_hz` from the publisher's numbering over the publish times
    /// (samples this tool missed count: they were published), the jitter (standard deviation
    /// of the intervals between consecutive samples) and the gaps in what the tool took.
    pub fn summary(&self) -> Value {
        let rate = match (self.first, self.last) {
            (Some((s0, t0)), Some((s1, t1))) if t1 > t0 => {
                (s1 - s0) as f64 / ((t1 - t0) as f64 * 1e-9)
            }
            _ => 0.0,
        };
        let n = self.intervals.len() as f64;
        let jitter = if self.intervals.len() > 1 {
            let mean = self.intervals.iter().sum::<f64>() / n;
            (self
                .intervals
                .iter()
                .map(|d| (d - mean).powi(2))
                .sum::<f64>()
                / (n - 1.0))
                .sqrt()
        } else {
            0.0
        };
        json!({
            "rate_hz": rate,
            "jitter_ms": jitter * 1e3,
            "gaps": self.gaps,
            "samples": self.taken,
        })
    }
}

/// Runs `ins hz`.
pub fn hz(args: HzArgs) -> Result<(), Failure> {
    let spec = resolve(&args.topic)?;
    let tool = Tool::open(&args.tool, "hz")?;
    struct Hz<'a>(&'a Tool, &'a HzArgs);
    impl Visit for Hz<'_> {
        type Out = Result<(), String>;
        fn visit<T: Topic>(self) -> Self::Out {
            let (tool, args) = (self.0, self.1);
            let (data, event) = tool.open_topic::<T>()?;
            let sub = tool.subscriber::<T>(&data, "hz")?;
            let listener = event
                .listener_builder()
                .create()
                .map_err(|e| format!("wake-up listener: {e:?}"))?;
            let mut window = RateWindow::default();
            let mut since = Instant::now();
            let mut lines = 0u64;
            let mut had_publisher = None;
            loop {
                while let Some(s) = sub.receive().map_err(|e| format!("receive: {e:?}"))? {
                    for h in s.payload().iter().map(|v| *v.header()) {
                        if !h.is_end_of_stream() {
                            window.take(h.stream_seq, h.publish_mono_ns);
                        }
                    }
                    drop(s);
                }
                if since.elapsed() >= Duration::from_secs(1) {
                    let mut v = window.summary();
                    v["topic"] = json!(T::SPEC.service_name());
                    v["window_s"] = json!(since.elapsed().as_secs_f64());
                    print_rate(&v, args.tool.json);
                    window = RateWindow::default();
                    since = Instant::now();
                    lines += 1;
                    if args.count.is_some_and(|c| lines >= c) {
                        return Ok(());
                    }
                }
                if publisher_gone::<T>(&data, &mut had_publisher, tool, "hz")? {
                    return Ok(());
                }
                let left = Duration::from_secs(1).saturating_sub(since.elapsed());
                if !nap(&listener, left.min(Duration::from_millis(100))) {
                    return Ok(());
                }
            }
        }
    }
    dispatch(spec, Hz(&tool, &args)).map_err(Failure::from)
}

fn print_rate(v: &Value, json_lines: bool) {
    if json_lines {
        println!("{v}");
    } else {
        println!(
            "{}: rate {:.2} Hz  jitter {:.3} ms  gaps {}  samples {}",
            v["topic"].as_str().unwrap_or_default(),
            v["rate_hz"].as_f64().unwrap_or(0.0),
            v["jitter_ms"].as_f64().unwrap_or(0.0),
            v["gaps"],
            v["samples"]
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topics_resolve_with_or_without_the_prefix() {
        assert_eq!(resolve("imu/raw").unwrap().topic, "imu/raw");
        assert_eq!(resolve("ins/v1/imu/raw").unwrap().topic, "imu/raw");
        assert_eq!(
            resolve("/ins/v1/health/status").unwrap().topic,
            "health/status"
        );
        let e = resolve("imu/nothing").unwrap_err();
        assert!(
            e.contains("imu/nothing") && e.contains("navigation/solution"),
            "{e}"
        );
    }

    #[test]
    fn rate_window_counts_what_was_published_and_what_was_missed() {
        let mut w = RateWindow::default();
        // 200 Hz, every 5 ms, samples 3 and 4 missed by the tool.
        for seq in (0..=20u64).filter(|s| *s != 3 && *s != 4) {
            w.take(seq, 1_000_000_000 + seq * 5_000_000);
        }
        let v = w.summary();
        assert!((v["rate_hz"].as_f64().unwrap() - 200.0).abs() < 1e-9);
        assert_eq!(v["gaps"], 1);
        assert_eq!(v["samples"], 19);
        assert!(v["jitter_ms"].as_f64().unwrap() < 1e-9);
    }
}
