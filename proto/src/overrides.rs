//! The one dotted-key override grammar: how a scenario is changed by a sweep file's `[set]`,
//! `[crossed]` and `[one_at_a_time]` keys, by `cogswarm run`'s flags (`--robots`, `--steps`,
//! `--seed`, `--trial`, `--imitation`, the fault flags and `--set KEY=VALUE`), and by
//! [`Scenario::set_robot_count`].
//!
//! ```text
//! override := key "=" value          set the value at key
//!           | key "+=" value         append the value to the list at key (created if missing)
//! key      := step ("." step)*
//! step     := name | name "[" index "]"     index: entry of an existing list, from 0
//! value    := a TOML value: 60, 0.5, true, "text", [1, 2], { robot = 3, tick = 50 }
//!           | a bare word that is no TOML value (letters, digits, - _ . + : @ /), taken as a
//!             string: needy, on-failure
//! ```
//!
//! For example `robots=60`, `steps=2000`, `imitation.enabled=false`, `imitation.who=needy`,
//! `goal[0].x=-3.0`, `faults.kill+={ robot = 3, tick = 50 }`, `faults.restart=on-failure`.
//!
//! An override applies to the scenario's TOML tree ([`scenario_tree`]): missing tables on the
//! way are created, and the tree is then read back as a scenario ([`read_tree`]), so that an
//! unknown key or a value of the wrong type is an error naming it; ranges are checked afterwards
//! by [`Scenario::validate`]. One key is special: `robots = N` (a whole number) replaces the
//! population by one group of N robots of the first group's kind (`robots = [...]` replaces the
//! groups as written); N = 0 is left to the validation, which refuses an empty population.

use crate::scenario::{RobotGroup, Scenario};
use serde::Deserialize;
use std::fmt;

/// The key that sets the population.
pub const ROBOTS_KEY: &str = "robots";

/// What an override does at its key.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Op {
    /// `key = value`: the value replaces what was there.
    Set,
    /// `key += value`: the value is appended to the list there.
    Append,
}

impl fmt::Display for Op {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Op::Set => "=",
            Op::Append => "+=",
        })
    }
}

/// One change to a scenario: a dotted key, what to do there and the value.
#[derive(Clone, Debug, PartialEq)]
pub struct Override {
    pub key: String,
    pub op: Op,
    pub value: toml::Value,
}

/// An override that cannot be read or applied.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum OverrideError {
    /// The text is not of the form `KEY=VALUE` or `KEY+=VALUE`.
    #[error("{text:?} is not an override: {reason}")]
    Syntax { text: String, reason: String },
    /// The key, the value and why they do not go together.
    #[error("`{key}` {op} {value}: {reason}")]
    Invalid {
        key: String,
        op: Op,
        value: String,
        reason: String,
    },
}

impl OverrideError {
    /// The key at fault (the whole text for a syntax error).
    pub fn key(&self) -> &str {
        match self {
            OverrideError::Syntax { text, .. } => text,
            OverrideError::Invalid { key, .. } => key,
        }
    }

    /// Why it is refused.
    pub fn reason(&self) -> &str {
        match self {
            OverrideError::Syntax { reason, .. } | OverrideError::Invalid { reason, .. } => reason,
        }
    }
}

impl Override {
    /// `key = value`.
    pub fn set(key: impl Into<String>, value: impl Into<toml::Value>) -> Override {
        Override {
            key: key.into(),
            op: Op::Set,
            value: value.into(),
        }
    }

    /// `key += value`.
    pub fn append(key: impl Into<String>, value: impl Into<toml::Value>) -> Override {
        Override {
            key: key.into(),
            op: Op::Append,
            value: value.into(),
        }
    }

    /// `key = n` for an unsigned number; refused past TOML's largest integer (2^63 - 1).
    pub fn set_whole(key: impl Into<String>, n: u64) -> Result<Override, OverrideError> {
        let key = key.into();
        match i64::try_from(n) {
            Ok(n) => Ok(Override::set(key, n)),
            Err(_) => Err(OverrideError::Invalid {
                key,
                op: Op::Set,
                value: n.to_string(),
                reason: format!("a TOML integer is at most {}", i64::MAX),
            }),
        }
    }

    /// Reads `KEY=VALUE` or `KEY+=VALUE` (spaces around the key and the value are ignored). The
    /// key's form is checked here; whether the scenario has it, when the override applies.
    pub fn parse(text: &str) -> Result<Override, OverrideError> {
        let syntax = |reason: &str| OverrideError::Syntax {
            text: text.to_string(),
            reason: reason.to_string(),
        };
        let (key, value) = text.split_once('=').ok_or_else(|| {
            syntax("expected KEY=VALUE or KEY+=VALUE (e.g. robots=60, imitation.enabled=false)")
        })?;
        let (key, op) = match key.strip_suffix('+') {
            Some(key) => (key.trim(), Op::Append),
            None => (key.trim(), Op::Set),
        };
        if key.is_empty() {
            return Err(syntax("the key is empty"));
        }
        let value_text = value.trim();
        let invalid = |reason: String| OverrideError::Invalid {
            key: key.to_string(),
            op,
            value: value_text.to_string(),
            reason,
        };
        steps(key).map_err(invalid)?;
        let value = parse_value(value_text).map_err(invalid)?;
        Ok(Override {
            key: key.to_string(),
            op,
            value,
        })
    }

    /// Applies the override to a scenario's TOML tree (see the module's documentation).
    pub fn apply(&self, tree: &mut toml::Value) -> Result<(), OverrideError> {
        self.apply_inner(tree).map_err(|reason| self.error(reason))
    }

    /// An error about this override.
    pub fn error(&self, reason: impl Into<String>) -> OverrideError {
        OverrideError::Invalid {
            key: self.key.clone(),
            op: self.op,
            value: show_value(&self.value),
            reason: reason.into(),
        }
    }

    fn apply_inner(&self, tree: &mut toml::Value) -> Result<(), String> {
        if self.key == ROBOTS_KEY && self.op == Op::Set {
            match &self.value {
                toml::Value::Integer(n) if *n >= 0 => {
                    let n = usize::try_from(*n).map_err(|_| format!("{n} robots do not fit"))?;
                    let groups: Vec<RobotGroup> = match tree.get(ROBOTS_KEY) {
                        Some(groups) => {
                            groups.clone().try_into().map_err(|e: toml::de::Error| {
                                format!("the robot groups it replaces do not read: {}", e.message())
                            })?
                        }
                        None => Vec::new(),
                    };
                    let groups = toml::Value::try_from(population(n, &groups))
                        .map_err(|e| format!("the robot groups do not serialise: {e}"))?;
                    tree.as_table_mut()
                        .ok_or("a scenario is a table")?
                        .insert(ROBOTS_KEY.into(), groups);
                    return Ok(());
                }
                toml::Value::Array(_) => {}
                other => {
                    return Err(format!(
                        "must be a number of robots (0 or more) or a list of robot groups, got {}",
                        show_value(other)
                    ))
                }
            }
        }
        let steps = steps(&self.key)?;
        let parts: Vec<&str> = self.key.split('.').collect();
        let mut node = tree;
        for (i, step) in steps.iter().enumerate() {
            let last = i + 1 == steps.len();
            let table = node
                .as_table_mut()
                .ok_or_else(|| format!("`{}` is not a table", parts[..i].join(".")))?;
            let slot = match *step {
                Step::Field(name) if last => {
                    let placeholder = match self.op {
                        Op::Set => toml::Value::Boolean(false),
                        Op::Append => toml::Value::Array(Vec::new()),
                    };
                    table.entry(name.to_string()).or_insert(placeholder)
                }
                Step::Field(name) => table
                    .entry(name.to_string())
                    .or_insert_with(|| toml::Value::Table(toml::Table::new())),
                Step::Entry(name, index) => {
                    let array = table
                        .get_mut(name)
                        .and_then(toml::Value::as_array_mut)
                        .ok_or_else(|| format!("`{name}` is not a list in this scenario"))?;
                    let len = array.len();
                    array
                        .get_mut(index)
                        .ok_or_else(|| format!("`{name}` has {len} entries, no [{index}]"))?
                }
            };
            if last {
                match self.op {
                    Op::Set => *slot = self.value.clone(),
                    Op::Append => slot
                        .as_array_mut()
                        .ok_or_else(|| format!("`{}` is not a list in this scenario", self.key))?
                        .push(self.value.clone()),
                }
                return Ok(());
            }
            node = slot;
        }
        Ok(())
    }
}

impl std::str::FromStr for Override {
    type Err = OverrideError;
    fn from_str(text: &str) -> Result<Override, OverrideError> {
        Override::parse(text)
    }
}

impl fmt::Display for Override {
    /// `key=value` or `key+=value`, the value as [`show_value`] writes it.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}{}{}", self.key, self.op, show_value(&self.value))
    }
}

/// The population `robots = n` makes of `groups`: one group of `n` robots of the first group's
/// kind (cognitive when there is no group).
pub fn population(n: usize, groups: &[RobotGroup]) -> Vec<RobotGroup> {
    let (kind, map) = groups
        .first()
        .map(|g| (g.kind, g.map.clone()))
        .unwrap_or_default();
    vec![RobotGroup {
        count: n,
        kind,
        map,
    }]
}

/// One step of a key: a field of a table, or an entry of a list in a field.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Step<'a> {
    Field(&'a str),
    Entry(&'a str, usize),
}

/// The steps of a dotted key, checked: no empty name, numeric indices.
fn steps(key: &str) -> Result<Vec<Step<'_>>, String> {
    key.split('.')
        .map(|part| {
            let step = match part.find('[') {
                Some(open) if part.ends_with(']') => {
                    let index: usize = part[open + 1..part.len() - 1]
                        .parse()
                        .map_err(|_| format!("`{part}`: the index must be a number"))?;
                    Step::Entry(&part[..open], index)
                }
                _ => Step::Field(part),
            };
            match step {
                Step::Field("") | Step::Entry("", _) => Err("empty key segment".to_string()),
                step => Ok(step),
            }
        })
        .collect()
}

/// Reads a value as written after `=`: a TOML value, or a bare word taken as a string.
pub fn parse_value(text: &str) -> Result<toml::Value, String> {
    let text = text.trim();
    if text.is_empty() {
        return Err("the value is empty".into());
    }
    match toml::Value::deserialize(toml::de::ValueDeserializer::new(text)) {
        Ok(value) => Ok(value),
        Err(_) if is_bare_word(text) => Ok(toml::Value::String(text.to_string())),
        Err(e) => Err(format!(
            "not a TOML value ({}); write a string in quotes",
            e.message().trim()
        )),
    }
}

fn is_bare_word(text: &str) -> bool {
    text.chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '+' | ':' | '@' | '/'))
}

/// A value as written in a sweep's condition id or a message: strings bare, numbers and
/// booleans as TOML writes them, anything else as TOML.
pub fn show_value(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::Float(f) => f.to_string(),
        toml::Value::Boolean(b) => b.to_string(),
        other => other.to_string(),
    }
}

/// The leaves of nested tables as (dotted key, value), in the tables' order; every value that is
/// not a table is a leaf. How a sweep file's `[set]` and factor tables name their keys.
pub fn flatten(table: &toml::Table) -> Vec<(String, toml::Value)> {
    fn walk(table: &toml::Table, prefix: &str, out: &mut Vec<(String, toml::Value)>) {
        for (k, v) in table {
            let key = if prefix.is_empty() {
                k.clone()
            } else {
                format!("{prefix}.{k}")
            };
            match v {
                toml::Value::Table(t) => walk(t, &key, out),
                other => out.push((key, other.clone())),
            }
        }
    }
    let mut out = Vec::new();
    walk(table, "", &mut out);
    out
}

/// The scenario as a TOML tree, the tree overrides apply to.
pub fn scenario_tree(scenario: &Scenario) -> toml::Value {
    toml::Value::try_from(scenario).expect("a scenario serialises")
}

/// Reads a tree back as a scenario: unknown keys and values of the wrong type are errors (the
/// message); value ranges are not checked (see [`Scenario::validate`]).
pub fn read_tree(tree: &toml::Value) -> Result<Scenario, String> {
    let mut tree = tree.clone();
    if let toml::Value::Table(t) = &mut tree {
        crate::scenario::fold_arena_scale(t)?;
    }
    tree.try_into()
        .map_err(|e: toml::de::Error| e.message().trim_end().to_string())
}

/// The scenario with `overrides` applied in order, read back but not validated. When the result
/// does not read back, the error names the first override after which it no longer does.
pub fn apply(scenario: &Scenario, overrides: &[Override]) -> Result<Scenario, OverrideError> {
    let base = scenario_tree(scenario);
    let mut tree = base.clone();
    for o in overrides {
        o.apply(&mut tree)?;
    }
    let reason = match read_tree(&tree) {
        Ok(scenario) => return Ok(scenario),
        Err(reason) => reason,
    };
    let mut tree = base;
    for o in overrides {
        o.apply(&mut tree)?;
        if let Err(reason) = read_tree(&tree) {
            return Err(o.error(reason));
        }
    }
    Err(match overrides.last() {
        Some(o) => o.error(reason),
        None => OverrideError::Syntax {
            text: String::new(),
            reason: format!("the scenario does not read back as itself: {reason}"),
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::faults::{HangAt, KillAt, RestartPolicy};
    use crate::RobotKind;

    fn parse(text: &str) -> Override {
        Override::parse(text).unwrap_or_else(|e| panic!("{text}: {e}"))
    }

    fn refused(text: &str) -> OverrideError {
        Override::parse(text).unwrap_err()
    }

    fn applied(texts: &[&str]) -> Result<Scenario, OverrideError> {
        let overrides: Vec<Override> = texts.iter().map(|t| parse(t)).collect();
        apply(&Scenario::paper(), &overrides)
    }

    #[test]
    fn texts_read_as_keys_operations_and_toml_values() {
        assert_eq!(parse("robots=60"), Override::set("robots", 60));
        assert_eq!(parse(" steps = 2000 "), Override::set("steps", 2000));
        assert_eq!(
            parse("imitation.enabled=false"),
            Override::set("imitation.enabled", false)
        );
        assert_eq!(
            parse("imitation.eta=0.1"),
            Override::set("imitation.eta", 0.1)
        );
        assert_eq!(
            parse("imitation.who=needy"),
            Override::set("imitation.who", "needy")
        );
        assert_eq!(
            parse("faults.restart=\"on-failure\""),
            parse("faults.restart=on-failure")
        );
        assert_eq!(parse("name=\"60\"").value, toml::Value::String("60".into()));
        assert_eq!(parse("goal[0].x=-3").value, toml::Value::Integer(-3));
        let kill = parse("faults.kill+={ robot = 3, tick = 50 }");
        assert_eq!(kill.op, Op::Append);
        assert_eq!(kill.key, "faults.kill");
        assert_eq!(kill.value["robot"].as_integer(), Some(3));
        assert_eq!(
            parse("arena.walls+=[0.0, 1.0, 2.0, 1.0]").value,
            toml::Value::Array(vec![0.0.into(), 1.0.into(), 2.0.into(), 1.0.into()])
        );
        assert_eq!(kill.to_string(), "faults.kill+={ robot = 3, tick = 50 }");
        assert_eq!(parse("robots=60").to_string(), "robots=60");
        assert_eq!(
            "seed=7".parse::<Override>().unwrap(),
            Override::set("seed", 7)
        );
    }

    #[test]
    fn bad_texts_are_refused_naming_the_key_the_value_and_the_reason() {
        let e = refused("robots60");
        assert!(matches!(e, OverrideError::Syntax { .. }), "{e:?}");
        assert!(e.to_string().contains("robots60") && e.to_string().contains("KEY=VALUE"));
        let e = refused("=5");
        assert_eq!(e.reason(), "the key is empty");
        let e = refused("steps=");
        assert_eq!(e.key(), "steps");
        assert_eq!(e.to_string(), "`steps` = : the value is empty");
        let e = refused("goal[x].y=1");
        assert_eq!(e.key(), "goal[x].y");
        assert_eq!(e.reason(), "`goal[x]`: the index must be a number");
        assert_eq!(
            e.to_string(),
            "`goal[x].y` = 1: `goal[x]`: the index must be a number"
        );
        let e = refused("imitation..eta=1");
        assert_eq!(e.reason(), "empty key segment");
        let e = refused("arena.walls=[1, 2");
        assert_eq!(e.key(), "arena.walls");
        assert!(e.to_string().contains("[1, 2") && e.reason().contains("not a TOML value"));
        let e = refused("a=b=c");
        assert_eq!(e.key(), "a");
        let e = refused("name=two words");
        assert!(e.reason().contains("quotes"), "{e}");
        let e = Override::set_whole("seed", u64::MAX).unwrap_err();
        assert_eq!(
            e.to_string(),
            "`seed` = 18446744073709551615: a TOML integer is at most 9223372036854775807"
        );
        assert_eq!(
            Override::set_whole("seed", 5).unwrap(),
            Override::set("seed", 5)
        );
    }

    #[test]
    fn overrides_change_the_scenario() {
        let s = applied(&[
            "robots=7",
            "steps=123",
            "seed=9",
            "trial=2",
            "imitation.enabled=false",
            "imitation.who=needy",
            "goal[1].x=-2.5",
            "body.alpha=0.0006",
        ])
        .unwrap();
        assert_eq!((s.robot_count(), s.steps, s.seed, s.trial), (7, 123, 9, 2));
        assert!(!s.imitation.enabled);
        assert_eq!(s.imitation.who, crate::ImitatorRule::Needy);
        assert_eq!(s.goals[1].x, -2.5);
        assert_eq!(s.body.alpha, 0.0006);
        // Everything else is the paper's.
        let mut expected = Scenario::paper();
        expected.steps = 123;
        expected.seed = 9;
        expected.trial = 2;
        expected.imitation.enabled = false;
        expected.imitation.who = crate::ImitatorRule::Needy;
        expected.goals[1].x = -2.5;
        expected.body.alpha = 0.0006;
        expected.robot_groups[0].count = 7;
        assert_eq!(s, expected);
    }

    #[test]
    fn appends_extend_lists_in_order_creating_them() {
        let s = applied(&[
            "faults.kill+={ robot = 3, tick = 50 }",
            "faults.kill+={ robot = 1, tick = 7 }",
            "faults.hang+={ robot = 2, tick = 9, ticks = 4 }",
            "faults.restart=on-failure",
            "faults.kill_rate=0.1",
        ])
        .unwrap();
        assert_eq!(
            s.faults.kill,
            vec![KillAt { robot: 3, tick: 50 }, KillAt { robot: 1, tick: 7 }]
        );
        assert_eq!(
            s.faults.hang,
            vec![HangAt {
                robot: 2,
                tick: 9,
                ticks: 4
            }]
        );
        assert_eq!(s.faults.restart, RestartPolicy::OnFailure);
        assert_eq!(s.faults.kill_rate, 0.1);
        // Appending after the scenario's own entries.
        let again = apply(&s, &[parse("faults.kill+={ robot = 0, tick = 1 }")]).unwrap();
        assert_eq!(again.faults.kill.len(), 3);
        assert_eq!(again.faults.kill[2], KillAt { robot: 0, tick: 1 });
    }

    #[test]
    fn robots_n_keeps_the_first_groups_kind_and_leaves_zero_to_the_validation() {
        let mut s = Scenario::paper();
        s.robot_groups = vec![
            crate::RobotGroup {
                count: 2,
                kind: RobotKind::Reactive,
                map: None,
            },
            crate::RobotGroup {
                count: 3,
                kind: RobotKind::Cognitive,
                map: None,
            },
        ];
        let n = apply(&s, &[Override::set("robots", 11)]).unwrap();
        assert_eq!(n.robot_groups.len(), 1);
        assert_eq!(
            (n.robot_groups[0].count, n.robot_groups[0].kind),
            (11, RobotKind::Reactive)
        );
        let groups = applied(&["robots=[{ count = 4, kind = \"reactive\" }, { count = 1 }]"]);
        assert_eq!(groups.unwrap().robot_count(), 5);
        let zero = applied(&["robots=0"]).unwrap();
        assert_eq!(zero.robot_count(), 0);
        let e = zero.validate("z").unwrap_err().to_string();
        assert!(e.contains("at least one robot"), "{e}");
        let e = applied(&["robots=-3"]).unwrap_err();
        assert_eq!(e.key(), "robots");
        assert!(e.to_string().contains("-3") && e.reason().contains("number of robots"));
        let e = applied(&["robots=many"]).unwrap_err();
        assert!(e.to_string().contains("many"), "{e}");
        // Scenario::set_robot_count is the same rule.
        let mut typed = s.clone();
        typed.set_robot_count(11);
        assert_eq!(typed, n);
    }

    #[test]
    fn wrong_keys_and_values_are_named() {
        let e = applied(&["steps=10", "imitation.etaa=0.1"]).unwrap_err();
        assert_eq!(e.key(), "imitation.etaa");
        assert!(e.reason().contains("unknown field"), "{e}");
        let e = applied(&["imitation.who=everyone"]).unwrap_err();
        assert_eq!(e.key(), "imitation.who");
        assert!(e.to_string().contains("everyone"), "{e}");
        let e = applied(&["steps=many"]).unwrap_err();
        assert_eq!(e.key(), "steps");
        let e = applied(&["steps.x=1"]).unwrap_err();
        assert_eq!(e.reason(), "`steps` is not a table");
        let e = applied(&["goal[7].x=1.0"]).unwrap_err();
        assert!(e.reason().contains("no [7]"), "{e}");
        let e = applied(&["body[0].x=1.0"]).unwrap_err();
        assert_eq!(e.reason(), "`body` is not a list in this scenario");
        let e = applied(&["steps+=1"]).unwrap_err();
        assert_eq!(e.reason(), "`steps` is not a list in this scenario");
        let e = applied(&["faults.kill+={ robot = 1 }"]).unwrap_err();
        assert_eq!(e.key(), "faults.kill");
        assert!(e.reason().contains("tick"), "{e}");
    }

    #[test]
    fn flatten_names_nested_keys_in_order() {
        let table: toml::Table = toml::from_str(
            "robots = 30\n\"imitation.eta\" = [0.1]\n[body]\nalpha = 1\n[imitation]\nwho = 2\n",
        )
        .unwrap();
        let keys: Vec<String> = flatten(&table).into_iter().map(|(k, _)| k).collect();
        assert_eq!(
            keys,
            vec!["robots", "imitation.eta", "body.alpha", "imitation.who"]
        );
    }
}
