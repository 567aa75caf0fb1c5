//! Which services a bridge forwards, which way and how often: parsed from the command line's
//! `SERVICE[:STACK][@HZ]` and checked before anything opens.
//!
//! Every Zenoh key is `tactus/<stack>/<service>`, named after the stack that owns the
//! service: the one that produces beats, samples and statuses, the one that takes goals. So
//! beats *out* go to `tactus/<this stack>/beats/predicted`; beats *in* come from
//! `tactus/<their stack>/beats/predicted`; goals *in* come to `tactus/<this stack>/interp/goal`
//! from anyone; goals *out* go to `tactus/<their stack>/interp/goal`.

use tactus_ipc::Topic;
use tactus_ipc::bus::{BeatTopic, GoalTopic, SampleTopic, StatusTopic};

/// A service a bridge can forward. The robot's command and state services are not among
/// them on purpose: only the interpolator commands a robot, and only on its own machine.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Service {
    /// The beat tracker's predictions (`BeatEvent`).
    Beats,
    /// The sampler's 1 kHz joint samples (`JointSample`).
    Samples,
    /// The interpolator's goal statuses (`GoalStatus`).
    Statuses,
    /// Trajectory goals to the interpolator (`TrajectoryGoal`).
    Goals,
}

impl Service {
    /// Every service, in the order `--help` lists them.
    pub const ALL: [Service; 4] = [
        Service::Beats,
        Service::Samples,
        Service::Statuses,
        Service::Goals,
    ];

    /// Its name on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Service::Beats => "beats",
            Service::Samples => "samples",
            Service::Statuses => "statuses",
            Service::Goals => "goals",
        }
    }

    /// Its iceoryx2 service below the stack's prefix (also the tail of its Zenoh key).
    pub fn leaf(self) -> &'static str {
        match self {
            Service::Beats => BeatTopic::LEAF,
            Service::Samples => SampleTopic::LEAF,
            Service::Statuses => StatusTopic::LEAF,
            Service::Goals => GoalTopic::LEAF,
        }
    }

    /// Whether the service's key is named after the stack that takes it in (goals), rather
    /// than the one that sends it out.
    pub fn owned_by_receiver(self) -> bool {
        self == Service::Goals
    }

    fn parse(text: &str) -> Result<Service, RouteError> {
        if let Some(s) = Service::ALL
            .iter()
            .find(|s| s.name() == text || s.leaf() == text)
        {
            return Ok(*s);
        }
        if text.starts_with("robot") || text == "commands" {
            return Err(RouteError::Forbidden(text.to_string()));
        }
        Err(RouteError::UnknownService(text.to_string()))
    }
}

/// Which way a route goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Direction {
    /// From this stack's iceoryx2 service to Zenoh.
    Out,
    /// From Zenoh to this stack's iceoryx2 service.
    In,
}

/// One forwarded service.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Route {
    /// The service.
    pub service: Service,
    /// Which way.
    pub direction: Direction,
    /// The other stack, for routes whose key it owns (beats, samples, statuses in; goals out).
    pub peer: Option<String>,
    /// At most this many messages per second (samples: on the tick grid); `None`: all.
    pub max_rate_hz: Option<f64>,
}

/// A route that cannot be.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RouteError {
    /// Not a service a bridge forwards.
    #[error("no service {0:?} to forward (services: beats, samples, statuses, goals)")]
    UnknownService(String),
    /// The robot's own services.
    #[error(
        "{0:?} never crosses a bridge: only the interpolator on the robot's own machine commands the robot (send goals instead)"
    )]
    Forbidden(String),
    /// The other stack is missing or should not be named.
    #[error("{route:?}: {why}")]
    Peer {
        /// The route as given.
        route: String,
        /// What is wrong.
        why: String,
    },
    /// The rate is not a positive number.
    #[error("{route:?}: the rate after '@' must be a number of messages per second above 0")]
    Rate {
        /// The route as given.
        route: String,
    },
    /// A stack name that cannot be part of a key.
    #[error("stack name {0:?}: use letters, digits, '-' and '_' only")]
    StackName(String),
    /// The same service twice in one direction.
    #[error("{service} {direction:?} is given twice")]
    Twice {
        /// The service.
        service: &'static str,
        /// The direction.
        direction: Direction,
    },
}

/// Checks that `name` can be a segment of a Zenoh key (no '/', '*', '$', '?', '#', '@').
pub fn check_stack_name(name: &str) -> Result<(), RouteError> {
    let ok = !name.is_empty()
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok {
        Ok(())
    } else {
        Err(RouteError::StackName(name.to_string()))
    }
}

impl Route {
    /// Parses `SERVICE[:STACK][@HZ]` for `direction`.
    pub fn parse(text: &str, direction: Direction) -> Result<Route, RouteError> {
        let (head, rate) = match text.split_once('@') {
            Some((head, rate)) => {
                let hz: f64 = rate.parse().map_err(|_| RouteError::Rate {
                    route: text.to_string(),
                })?;
                if !(hz.is_finite() && hz > 0.0) {
                    return Err(RouteError::Rate {
                        route: text.to_string(),
                    });
                }
                (head, Some(hz))
            }
            None => (text, None),
        };
        let (service, peer) = match head.split_once(':') {
            Some((service, peer)) => (service, Some(peer.to_string())),
            None => (head, None),
        };
        let service = Service::parse(service)?;
        let needs_peer = match direction {
            Direction::Out => service.owned_by_receiver(),
            Direction::In => !service.owned_by_receiver(),
        };
        match (&peer, needs_peer) {
            (None, true) => {
                return Err(RouteError::Peer {
                    route: text.to_string(),
                    why: format!(
                        "name the stack they {} ({}:STACK)",
                        match direction {
                            Direction::Out => "go to",
                            Direction::In => "come from",
                        },
                        service.name()
                    ),
                });
            }
            (Some(_), false) => {
                return Err(RouteError::Peer {
                    route: text.to_string(),
                    why: format!(
                        "{} {} are this stack's own key (tactus/<this stack>/{}): name no stack",
                        service.name(),
                        match direction {
                            Direction::Out => "out",
                            Direction::In => "in",
                        },
                        service.leaf()
                    ),
                });
            }
            (Some(p), true) => check_stack_name(p)?,
            (None, false) => {}
        }
        Ok(Route {
            service,
            direction,
            peer,
            max_rate_hz: rate,
        })
    }

    /// The Zenoh key of this route for a bridge of stack `this_stack`.
    pub fn key(&self, this_stack: &str) -> String {
        let owner = self.peer.as_deref().unwrap_or(this_stack);
        service_key(owner, self.service)
    }

    /// How a person reads it: `beats out → tactus/stage/beats/predicted (100/s)`.
    pub fn describe(&self, this_stack: &str) -> String {
        let arrow = match self.direction {
            Direction::Out => "out →",
            Direction::In => "in ←",
        };
        let rate = self
            .max_rate_hz
            .map(|hz| format!(" (at most {hz}/s)"))
            .unwrap_or_default();
        format!(
            "{} {arrow} {}{rate}",
            self.service.name(),
            self.key(this_stack)
        )
    }
}

/// The key of `service` of stack `stack`.
pub fn service_key(stack: &str, service: Service) -> String {
    format!("tactus/{stack}/{}", service.leaf())
}

/// The key where stack `stack`'s bridge answers clock queries.
pub fn clock_key(stack: &str) -> String {
    format!("tactus/{stack}/clock")
}

/// The liveliness key a bridge of `stack` holds while it runs.
pub fn alive_key(stack: &str) -> String {
    format!("tactus/{stack}/bridge")
}

/// Checks a set of routes: no service twice in the same direction.
pub fn check_routes(routes: &[Route]) -> Result<(), RouteError> {
    for (k, r) in routes.iter().enumerate() {
        if routes[..k]
            .iter()
            .any(|o| o.service == r.service && o.direction == r.direction)
        {
            return Err(RouteError::Twice {
                service: r.service.name(),
                direction: r.direction,
            });
        }
    }
    Ok(())
}

/// Downsampling of one route: samples on their tick grid (every `every_ticks`-th tick, as a
/// recording would keep them), other messages at most one per `min_interval_ns`.
#[derive(Debug, Clone)]
pub struct RateGate {
    every_ticks: u64,
    min_interval_ns: u64,
    last_ns: Option<u64>,
}

impl RateGate {
    /// A gate for `max_rate_hz` (`None`: everything passes).
    pub fn new(max_rate_hz: Option<f64>) -> RateGate {
        match max_rate_hz {
            None => RateGate {
                every_ticks: 1,
                min_interval_ns: 0,
                last_ns: None,
            },
            Some(hz) => RateGate {
                every_ticks: ((1000.0 / hz).round() as u64).max(1),
                min_interval_ns: (1e9 / hz) as u64,
                last_ns: None,
            },
        }
    }

    /// Whether the sample of robot tick `tick` passes.
    pub fn tick(&self, tick: u64) -> bool {
        tick.is_multiple_of(self.every_ticks)
    }

    /// Whether a message at time `now_ns` passes (and if so, counts it as the last).
    pub fn time(&mut self, now_ns: u64) -> bool {
        let pass = self
            .last_ns
            .is_none_or(|last| now_ns.saturating_sub(last) >= self.min_interval_ns);
        if pass {
            self.last_ns = Some(now_ns);
        }
        pass
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn routes_parse_with_their_peer_and_rate() {
        let r = Route::parse("samples@100", Direction::Out).unwrap();
        assert_eq!(r.service, Service::Samples);
        assert_eq!(r.max_rate_hz, Some(100.0));
        assert_eq!(r.key("robot1"), "tactus/robot1/sampler/joints");
        let r = Route::parse("beats:stage", Direction::In).unwrap();
        assert_eq!(r.key("robot1"), "tactus/stage/beats/predicted");
        let r = Route::parse("goals", Direction::In).unwrap();
        assert_eq!(r.key("robot1"), "tactus/robot1/interp/goal");
        let r = Route::parse("goals:robot2", Direction::Out).unwrap();
        assert_eq!(r.key("laptop"), "tactus/robot2/interp/goal");
        assert_eq!(
            r.describe("laptop"),
            "goals out → tactus/robot2/interp/goal"
        );
        // The iceoryx2 leaf names work too.
        assert_eq!(
            Route::parse("beats/predicted", Direction::Out)
                .unwrap()
                .service,
            Service::Beats
        );
    }

    #[test]
    fn robot_services_bad_peers_and_rates_are_refused_by_name() {
        for forbidden in ["robot/command", "robot/state", "commands"] {
            for d in [Direction::In, Direction::Out] {
                let err = Route::parse(forbidden, d).unwrap_err();
                assert!(matches!(err, RouteError::Forbidden(_)), "{err}");
                assert!(err.to_string().contains("never crosses a bridge"));
            }
        }
        let err = Route::parse("beats", Direction::In).unwrap_err();
        assert!(err.to_string().contains("beats:STACK"), "{err}");
        let err = Route::parse("beats:stage", Direction::Out).unwrap_err();
        assert!(err.to_string().contains("name no stack"), "{err}");
        let err = Route::parse("goals", Direction::Out).unwrap_err();
        assert!(err.to_string().contains("go to"), "{err}");
        assert!(matches!(
            Route::parse("beats:st/age", Direction::In),
            Err(RouteError::StackName(_))
        ));
        for bad in ["samples@0", "samples@-3", "samples@fast", "samples@inf"] {
            assert!(
                matches!(
                    Route::parse(bad, Direction::Out),
                    Err(RouteError::Rate { .. })
                ),
                "{bad}"
            );
        }
        assert!(matches!(
            Route::parse("chatter", Direction::Out),
            Err(RouteError::UnknownService(_))
        ));
        let twice = [
            Route::parse("beats", Direction::Out).unwrap(),
            Route::parse("beats@10", Direction::Out).unwrap(),
        ];
        assert!(matches!(
            check_routes(&twice),
            Err(RouteError::Twice { .. })
        ));
    }

    #[test]
    fn gates_keep_the_tick_grid_and_the_interval() {
        let gate = RateGate::new(Some(100.0));
        let passed: Vec<u64> = (0..50).filter(|t| gate.tick(*t)).collect();
        assert_eq!(passed, vec![0, 10, 20, 30, 40]);
        assert!((0..5).all(|t| RateGate::new(None).tick(t)));
        let mut gate = RateGate::new(Some(10.0));
        assert!(gate.time(1_000));
        assert!(!gate.time(50_000_000));
        assert!(gate.time(100_001_000));
        assert!(
            RateGate::new(Some(5000.0)).tick(7),
            "faster than 1 kHz keeps every tick"
        );
    }
}
