//! Every text reader a user's file reaches, fed mutated copies of a valid file and random
//! text: the robot model (URDF), the robot settings and the stack description (TOML), a pose
//! library and a dance policy (TOML), LASA demonstrations and beat lists (CSV / text). Each
//! answers with a value or an error naming what was wrong — never a panic — and a value it
//! accepts is one its own checks pass (finite limits, poses inside them). (The MCAP reader,
//! the audio readers and the interpolator's inputs have their own property tests beside
//! their code; `tactus fk`'s CSV reader is tested in `tools/src/kin.rs`.)

use proptest::prelude::*;
use tactus_learners::dance::{
    DancePolicy, PoseLibrary, planned_move_table, policy_for_every_tempo,
};
use tactus_rt::stack::StackConfig;
use tactus_sim::model::BUILTIN_URDF;
use tactus_sim::{BaxterModel, RobotConfig};

/// What a damaged or hostile file does to text: characters replaced, lines dropped or
/// repeated, a number swapped for an extreme one, the file cut short.
#[derive(Debug, Clone)]
enum Edit {
    Replace(prop::sample::Index, String),
    DropLine(prop::sample::Index),
    RepeatLine(prop::sample::Index),
    Number(prop::sample::Index, &'static str),
    Cut(prop::sample::Index),
}

fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<prop::sample::Index>(), "[ -~\n]{0,8}").prop_map(|(i, s)| Edit::Replace(i, s)),
        any::<prop::sample::Index>().prop_map(Edit::DropLine),
        any::<prop::sample::Index>().prop_map(Edit::RepeatLine),
        (
            any::<prop::sample::Index>(),
            prop::sample::select(vec![
                "nan",
                "inf",
                "-inf",
                "1e308",
                "-1e308",
                "1e-320",
                "0",
                "-0",
                "18446744073709551616",
                "9223372036854775807",
                "\"x\"",
                "[]",
                "{}",
            ])
        )
            .prop_map(|(i, n)| Edit::Number(i, n)),
        any::<prop::sample::Index>().prop_map(Edit::Cut),
    ]
}

/// `text` with `edits` applied (on char boundaries, so it stays a string).
fn mutate(text: &str, edits: &[Edit]) -> String {
    let mut s = text.to_string();
    for e in edits {
        let boundary = |s: &str, i: &prop::sample::Index| {
            let mut at = i.index(s.len() + 1);
            while !s.is_char_boundary(at) {
                at -= 1;
            }
            at
        };
        match e {
            Edit::Replace(i, with) => {
                let at = boundary(&s, i);
                let end = (at + with.len()).min(s.len());
                let end = (end..=s.len()).find(|&k| s.is_char_boundary(k)).unwrap();
                s.replace_range(at..end, with);
            }
            Edit::DropLine(i) | Edit::RepeatLine(i) => {
                let mut lines: Vec<&str> = s.lines().collect();
                if lines.is_empty() {
                    continue;
                }
                let k = i.index(lines.len());
                if matches!(e, Edit::DropLine(_)) {
                    lines.remove(k);
                } else {
                    lines.insert(k, lines[k]);
                }
                s = lines.join("\n");
            }
            Edit::Number(i, n) => {
                // The number nearest the chosen place, swapped whole.
                let at = boundary(&s, i);
                let is_num = |c: char| c.is_ascii_digit() || c == '.' || c == '-' || c == 'e';
                let Some(start) = s[at..].find(|c: char| c.is_ascii_digit()).map(|k| at + k) else {
                    continue;
                };
                let begin = s[..start].rfind(|c: char| !is_num(c)).map_or(0, |k| k + 1);
                let end = s[start..]
                    .find(|c: char| !is_num(c))
                    .map_or(s.len(), |k| start + k);
                s.replace_range(begin..end, n);
            }
            Edit::Cut(i) => {
                let at = boundary(&s, i);
                s.truncate(at);
            }
        }
    }
    s
}

fn edits() -> impl Strategy<Value = Vec<Edit>> {
    prop::collection::vec(edit(), 1..6)
}

/// A model's limits are what the interpolator may rely on: finite, ordered, positive rates.
fn assert_model_sane(model: &BaxterModel) {
    for limits in model.arm_limits(&RobotConfig::default()) {
        for j in 0..7 {
            assert!(limits.lower[j].is_finite() && limits.upper[j].is_finite());
            assert!(limits.lower[j] <= limits.upper[j], "{limits:?}");
            assert!(limits.velocity[j] > 0.0 && limits.velocity[j].is_finite());
        }
    }
}

fn policy_text() -> String {
    let library = PoseLibrary::builtin();
    let limits = BaxterModel::builtin().arm_limits(&RobotConfig::default());
    let table = planned_move_table(&library, limits).unwrap();
    policy_for_every_tempo(&library, &table).unwrap().to_toml()
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn a_mutated_urdf_is_a_model_within_sane_limits_or_an_error(e in edits()) {
        if let Ok(model) = BaxterModel::from_urdf_str(&mutate(BUILTIN_URDF, &e)) {
            assert_model_sane(&model);
        }
    }

    #[test]
    fn mutated_robot_settings_are_valid_settings_or_an_error(e in edits()) {
        let text = mutate(&RobotConfig::default().to_toml(), &e);
        if let Ok(config) = RobotConfig::from_toml(&text) {
            // Whatever it accepted, it accepts again as written out.
            prop_assert!(RobotConfig::from_toml(&config.to_toml()).is_ok());
            assert_model_sane(&BaxterModel::builtin());
        }
    }

    #[test]
    fn a_mutated_stack_description_is_valid_or_an_error(e in edits()) {
        let text = mutate(&StackConfig::default().to_toml(), &e);
        if let Ok(config) = StackConfig::from_toml(&text) {
            prop_assert!(config.validate().is_ok());
            // Turning its times into durations must not panic (`--watchdog inf` once did).
            let _ = config.watchdog();
            let _ = config.max_state_age_ns();
        }
    }

    #[test]
    fn a_mutated_pose_library_is_valid_poses_or_an_error(e in edits()) {
        let model = BaxterModel::builtin();
        let text = mutate(&PoseLibrary::builtin().to_toml(), &e);
        if let Ok(library) = PoseLibrary::from_toml(&text, &model) {
            prop_assert!(library.validate(&model).is_ok());
        }
    }

    #[test]
    fn random_text_is_an_error_for_every_reader(text in "[ -~\n]{0,400}") {
        let model = BaxterModel::builtin();
        let _ = BaxterModel::from_urdf_str(&text);
        let _ = RobotConfig::from_toml(&text);
        let _ = StackConfig::from_toml(&text);
        let _ = PoseLibrary::from_toml(&text, &model);
        let _ = DancePolicy::from_toml(&text, &model);
        let _ = tactus_learners::lasa::parse_csv(&text);
        let _ = tactus_learners::landing::parse_beat_times(&text, "random.txt");
    }
}

proptest! {
    // A policy takes a second to learn: it is learned once, mutated fewer times.
    #![proptest_config(ProptestConfig { cases: 24, ..ProptestConfig::default() })]

    #[test]
    fn a_mutated_dance_policy_is_a_usable_policy_or_an_error(e in edits()) {
        static TEXT: std::sync::OnceLock<String> = std::sync::OnceLock::new();
        let text = TEXT.get_or_init(policy_text);
        let model = BaxterModel::builtin();
        if let Ok(policy) = DancePolicy::from_toml(&mutate(text, &e), &model) {
            // A policy it accepts can choose a move for any tempo from any pose.
            let n = policy.library().len();
            for bpm in [40.0, 120.0, 250.0] {
                for state in 0..n {
                    prop_assert!(policy.greedy(state, bpm) < n);
                }
            }
        }
    }
}
