//! Fault plans for `nodswarm run --chaos PLAN`: which process to kill or hang, when, and
//! how it comes back. A plan is faults separated by `;` (or new lines, with `#` comments
//! in a file), each `ACTION TARGET at T s[, RECOVERY after D s]`:
//!
//! - ACTION: `kill` (SIGKILL) or `stop` (SIGSTOP, a hung process);
//! - TARGET: `world`, `monitor`, `agent N`, `N agents` or `P% agents`;
//! - `at T s`: when the run reaches simulated time T;
//! - RECOVERY: `restart` after a kill, `cont` (SIGCONT) after a stop; `after D s` is wall
//!   time after the fault, since simulated time stands still while the world is down.
//!
//! The world and the monitor must come back (the run cannot end without them); agents may
//! stay dead. This is a pure grammar: it signals nothing and reads no clock; the launcher
//! (`launch/faults.rs`) carries a plan out. A plan prints back in the same syntax
//! (`render`), and `random.rs` draws one from a seed (`run --chaos random:SEED`,
//! `nodswarm chaos`).

use std::fmt;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    Kill,
    Stop,
}

/// One process of the run: what a fault finally hits, once a choice of agents is made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Process {
    World,
    Monitor,
    Agent(u32),
}

/// What a fault names: one process, or a choice of agents made when the fault is due.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Target {
    One(Process),
    /// This many agents, chosen by the run's seed among those running.
    Agents(u32),
    /// This percentage of the agents (rounded up), chosen the same way.
    Percent(f64),
}

#[derive(Debug, Clone, PartialEq)]
pub struct Fault {
    /// The fault as written, for logs and events.
    pub text: String,
    pub action: Action,
    pub target: Target,
    pub at_s: f64,
    /// Wall seconds after the fault at which the process is restarted (kill) or continued
    /// (stop).
    pub recover_after_s: Option<f64>,
}

impl Fault {
    /// A fault from its parts; its text is the canonical one `Display` prints.
    pub fn new(action: Action, target: Target, at_s: f64, recover_after_s: Option<f64>) -> Self {
        let mut f = Self {
            text: String::new(),
            action,
            target,
            at_s,
            recover_after_s,
        };
        f.text = f.to_string();
        f
    }
}

/// The fault in plan syntax, from its parts: `kill agent 3 at 12.5 s, restart after 0.4 s`.
/// Numbers print as the shortest text that parses back to the same value, so `parse` of
/// this text gives this fault again.
impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {} at {} s", self.action, self.target, self.at_s)?;
        if let Some(after) = self.recover_after_s {
            write!(f, ", {} after {after} s", recovery_word(self.action))?;
        }
        Ok(())
    }
}

/// A plan as a file `parse` reads: one fault per line.
pub fn render(faults: &[Fault]) -> String {
    faults.iter().map(|f| format!("{f}\n")).collect()
}

/// A plan on one line, as `--chaos` takes it inline: faults separated by `; `.
pub fn inline(faults: &[Fault]) -> String {
    faults
        .iter()
        .map(ToString::to_string)
        .collect::<Vec<_>>()
        .join("; ")
}

impl fmt::Display for Action {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Action::Kill => "kill",
            Action::Stop => "stop",
        })
    }
}

impl fmt::Display for Process {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Process::World => write!(f, "world"),
            Process::Monitor => write!(f, "monitor"),
            Process::Agent(id) => write!(f, "agent {id}"),
        }
    }
}

impl fmt::Display for Target {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Target::One(p) => p.fmt(f),
            Target::Agents(n) => write!(f, "{n} agents"),
            Target::Percent(p) => write!(f, "{p}% agents"),
        }
    }
}

/// A plan that cannot be parsed: which fault, which word, and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("chaos fault {index} (`{fault}`): {reason}")]
pub struct PlanError {
    /// 1-based position in the plan.
    pub index: usize,
    pub fault: String,
    pub reason: String,
}

/// Splits "20%" into "20", "%" and "8s" into "8", "s"; commas are words of their own.
fn words(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    for raw in text.replace(',', " , ").split_whitespace() {
        let w = raw.to_ascii_lowercase();
        let digits = w
            .char_indices()
            .take_while(|(_, c)| c.is_ascii_digit() || *c == '.')
            .last()
            .map(|(i, c)| i + c.len_utf8());
        match digits {
            Some(end) if end < w.len() => {
                out.push(w[..end].to_owned());
                out.push(w[end..].to_owned());
            }
            _ => out.push(w),
        }
    }
    out
}

struct Cursor<'a> {
    words: &'a [String],
    at: usize,
}

impl Cursor<'_> {
    fn next(&mut self) -> Option<&str> {
        let w = self.words.get(self.at)?;
        self.at += 1;
        Some(w)
    }
    fn peek(&self) -> Option<&str> {
        self.words.get(self.at).map(String::as_str)
    }
    fn expect(&mut self, want: &str) -> Result<(), String> {
        match self.next() {
            Some(w) if w == want => Ok(()),
            Some(w) => Err(format!("expected `{want}`, found `{w}`")),
            None => Err(format!("expected `{want}`, found the end")),
        }
    }
    /// A number of seconds: `8 s`, `8s`, `8 sec` or `8` followed by nothing else.
    fn seconds(&mut self, what: &str) -> Result<f64, String> {
        let w = self
            .next()
            .ok_or_else(|| format!("expected {what} in seconds, found the end"))?
            .to_owned();
        let v: f64 = w
            .parse()
            .map_err(|_| format!("expected {what} in seconds, found `{w}`"))?;
        if !(0.0..=1e7).contains(&v) {
            return Err(format!("{what} `{w}` must be 0 to 10000000 s"));
        }
        if matches!(
            self.peek(),
            Some("s" | "sec" | "secs" | "second" | "seconds")
        ) {
            self.next();
        }
        Ok(v)
    }
}

fn parse_fault(text: &str) -> Result<Fault, String> {
    let words = words(text);
    let mut c = Cursor {
        words: &words,
        at: 0,
    };
    let action = match c.next() {
        Some("kill") => Action::Kill,
        Some("stop") => Action::Stop,
        Some(w) => return Err(format!("unknown action `{w}`; expected `kill` or `stop`")),
        None => return Err("empty fault".into()),
    };
    let target = parse_target(&mut c, action)?;
    c.expect("at")?;
    let at_s = c.seconds("the time")?;
    let recover_after_s = parse_recovery(&mut c, action)?;
    if recover_after_s.is_none() && matches!(target, Target::One(Process::World | Process::Monitor))
    {
        return Err(format!(
            "the {target} must come back for the run to end: add `, {} after D s`",
            recovery_word(action)
        ));
    }
    Ok(Fault {
        text: text.trim().to_owned(),
        action,
        target,
        at_s,
        recover_after_s,
    })
}

/// The word that brings back what `action` took down: `restart` or `cont`.
fn recovery_word(action: Action) -> &'static str {
    match action {
        Action::Kill => "restart",
        Action::Stop => "cont",
    }
}

/// `world`, `monitor`, `agent N`, `N agents` or `P% agents`, after `action`.
fn parse_target(c: &mut Cursor<'_>, action: Action) -> Result<Target, String> {
    match c.next() {
        Some("world") => Ok(Target::One(Process::World)),
        Some("monitor") => Ok(Target::One(Process::Monitor)),
        Some("agent") => {
            let w = c.next().ok_or("expected an agent id after `agent`")?.to_owned();
            Ok(Target::One(Process::Agent(w.parse().map_err(|_| {
                format!("expected an agent id after `agent`, found `{w}`")
            })?)))
        }
        Some(w) if w.chars().next().is_some_and(|ch| ch.is_ascii_digit()) => {
            let w = w.to_owned();
            parse_agents(c, &w)
        }
        Some(w) => Err(format!(
            "unknown target `{w}`; expected `world`, `monitor`, `agent N`, `N agents` or `P% agents`"
        )),
        None => Err(format!("expected a target after `{action}`")),
    }
}

/// `N agents` or `P% agents`, with the number `w` read already.
fn parse_agents(c: &mut Cursor<'_>, w: &str) -> Result<Target, String> {
    let percent = c.peek() == Some("%");
    if percent {
        c.next();
    }
    match c.next() {
        Some("agents" | "agent") => {}
        Some(x) => return Err(format!("expected `agents` after `{w}`, found `{x}`")),
        None => return Err(format!("expected `agents` after `{w}`")),
    }
    if percent {
        let p: f64 = w.parse().map_err(|_| format!("bad percentage `{w}`"))?;
        if !(p > 0.0 && p <= 100.0) {
            return Err(format!("percentage `{w}` must be in (0, 100]"));
        }
        Ok(Target::Percent(p))
    } else {
        let n: u32 = w.parse().map_err(|_| format!("bad agent count `{w}`"))?;
        if n == 0 {
            return Err("agent count `0` hits nothing".into());
        }
        Ok(Target::Agents(n))
    }
}

/// `, restart after D s` (after a kill) or `, cont after D s` (after a stop), if the
/// fault goes on; nothing may follow it.
fn parse_recovery(c: &mut Cursor<'_>, action: Action) -> Result<Option<f64>, String> {
    if c.peek().is_none() {
        return Ok(None);
    }
    c.expect(",")?;
    let want = recovery_word(action);
    match c.next() {
        Some(w) if w == want => {}
        Some(w) => {
            return Err(format!(
                "unknown recovery `{w}`; after `{action}` expected `{want}`"
            ))
        }
        None => return Err(format!("expected `{want}` after `,`")),
    }
    c.expect("after")?;
    let after = c.seconds("the delay")?;
    if let Some(w) = c.next() {
        return Err(format!("unexpected `{w}` after the recovery"));
    }
    Ok(Some(after))
}

/// The most faults a plan may hold: each becomes a signal sent and a record kept, and a
/// thousand already exceeds what a run of the lengths a scenario allows can tell apart.
pub const MAX_FAULTS: usize = 1000;

/// Parses a plan; faults come back sorted by `at` (stable for equal times). A plan of
/// more than `MAX_FAULTS` faults is refused at the first one past the bound.
pub fn parse(plan: &str) -> Result<Vec<Fault>, PlanError> {
    let mut faults = Vec::new();
    let cleaned: Vec<&str> = plan
        .lines()
        .map(|l| l.split('#').next().unwrap_or(""))
        .collect();
    let joined = cleaned.join(";");
    for (i, text) in joined
        .split(';')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .enumerate()
    {
        if i == MAX_FAULTS {
            return Err(PlanError {
                index: i + 1,
                fault: text.to_owned(),
                reason: format!("a plan holds at most {MAX_FAULTS} faults"),
            });
        }
        let fault = parse_fault(text).map_err(|reason| PlanError {
            index: i + 1,
            fault: text.to_owned(),
            reason,
        })?;
        faults.push(fault);
    }
    faults.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    Ok(faults)
}

/// Checks the plan against the run: agent ids exist, and faults happen before the end.
pub fn check(faults: &[Fault], agents: u32, duration_s: f64) -> Result<(), String> {
    for f in faults {
        if let Target::One(Process::Agent(id)) = f.target {
            if id >= agents {
                return Err(format!(
                    "chaos fault `{}`: no agent {id} among {agents}",
                    f.text
                ));
            }
        }
        if let Target::Agents(n) = f.target {
            if n > agents {
                return Err(format!(
                    "chaos fault `{}`: {n} agents, but the run has {agents}",
                    f.text
                ));
            }
        }
        if f.at_s >= duration_s {
            return Err(format!(
                "chaos fault `{}`: at {} s, but the run ends at {duration_s} s",
                f.text, f.at_s
            ));
        }
    }
    Ok(())
}

/// How many of `n` agents a target hits.
pub fn count_of(target: Target, n: usize) -> usize {
    match target {
        Target::One(Process::World | Process::Monitor) => 0,
        Target::One(Process::Agent(_)) => 1,
        Target::Agents(k) => (k as usize).min(n),
        // Rounded up, without the float error that makes 7% of 100 come out as 8.
        Target::Percent(p) => ((p * n as f64 / 100.0 - 1e-9).ceil().max(0.0) as usize).min(n),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_of_more_faults_than_the_bound_is_refused_naming_the_bound() {
        let fault = "stop agent 1 at 1s, cont after 1s";
        let most = vec![fault; MAX_FAULTS].join("; ");
        assert_eq!(parse(&most).expect("at the bound").len(), MAX_FAULTS);
        let over = format!("{most}; {fault}");
        let e = parse(&over).expect_err("past the bound");
        assert_eq!(e.index, MAX_FAULTS + 1);
        assert!(e.to_string().contains("at most 1000 faults"), "{e}");
    }

    #[test]
    fn the_issue_plan_parses_in_order() {
        let plan = "kill world at 8s, restart after 1s; kill agent 3 at 30s, restart after 2s; \
                    stop agent 5 at 50s, cont after 3s; kill monitor at 70s, restart after 1s; \
                    kill 20% agents at 80s";
        let f = parse(plan).expect("parses");
        assert_eq!(f.len(), 5);
        assert_eq!(
            (f[0].action, f[0].target, f[0].at_s, f[0].recover_after_s),
            (Action::Kill, Target::One(Process::World), 8.0, Some(1.0))
        );
        assert_eq!(
            (f[1].target, f[1].recover_after_s),
            (Target::One(Process::Agent(3)), Some(2.0))
        );
        assert_eq!(
            (f[2].action, f[2].target, f[2].at_s),
            (Action::Stop, Target::One(Process::Agent(5)), 50.0)
        );
        assert_eq!(f[3].target, Target::One(Process::Monitor));
        assert_eq!(
            (f[4].target, f[4].recover_after_s),
            (Target::Percent(20.0), None)
        );
        assert_eq!(count_of(f[4].target, 12), 3);
        assert_eq!(count_of(Target::Percent(7.0), 100), 7);
        assert_eq!(count_of(Target::Percent(28.0), 25), 7);
        assert_eq!(count_of(Target::Percent(1.0), 10), 1);
    }

    #[test]
    fn spaces_case_units_comments_and_order_are_forgiven() {
        let f =
            parse("# a file\nKILL Agent 2 at 12 s , restart after 0.5 sec\n\nkill 3 agents at 5\n")
                .expect("parses");
        assert_eq!(f[0].target, Target::Agents(3), "sorted by time");
        assert_eq!(
            (f[1].target, f[1].at_s, f[1].recover_after_s),
            (Target::One(Process::Agent(2)), 12.0, Some(0.5))
        );
    }

    fn err(plan: &str) -> PlanError {
        parse(plan).expect_err("accepted a bad plan")
    }

    #[test]
    fn a_bad_plan_names_the_fault_and_the_word() {
        let e = err("kill world at 8s, restart after 1s; kill agnet 3 at 30s");
        assert_eq!(e.index, 2);
        assert_eq!(e.fault, "kill agnet 3 at 30s");
        assert!(e.reason.contains("`agnet`"), "{e}");
        assert!(err("smash world at 1s").reason.contains("`smash`"));
        assert!(err("kill agent x at 1s").reason.contains("`x`"));
        assert!(err("kill agent 1 in 1s").reason.contains("`in`"));
        assert!(err("kill agent 1 at soon").reason.contains("`soon`"));
        assert!(err("kill agent 1 at 1s, cont after 1s")
            .reason
            .contains("`cont`"));
        assert!(err("stop agent 1 at 1s, restart after 1s")
            .reason
            .contains("`restart`"));
        assert!(err("kill agent 1 at 1s, restart after 1s now")
            .reason
            .contains("`now`"));
        assert!(err("kill 120% agents at 1s").reason.contains("120"));
        assert!(err("kill world at 3s").reason.contains("restart after"));
        assert!(err("stop monitor at 3s").reason.contains("cont after"));
        assert!(err("kill agent 1 at -1s").reason.contains("`-1s`"));
    }

    #[test]
    fn faults_are_checked_against_the_run() {
        let f = parse("kill agent 12 at 1s").expect("parses");
        assert!(check(&f, 12, 60.0)
            .expect_err("accepted")
            .contains("no agent 12"));
        let f = parse("kill agent 1 at 61s").expect("parses");
        assert!(check(&f, 12, 60.0)
            .expect_err("accepted")
            .contains("ends at 60"));
        let f = parse("kill 13 agents at 1s").expect("parses");
        assert!(check(&f, 12, 60.0).is_err());
        assert!(check(&parse("kill agent 11 at 59s").expect("parses"), 12, 60.0).is_ok());
    }

    #[test]
    fn a_plan_prints_in_its_own_syntax_and_parses_back_to_itself() {
        let plan = parse(
            "kill world at 8s, restart after 1s; stop agent 5 at 50.25s, cont after 0.3s; \
             kill 20% agents at 80s; kill 2 agents at 81 s, restart after 0.05 s",
        )
        .expect("parses");
        let text = render(&plan);
        assert_eq!(
            text,
            "kill world at 8 s, restart after 1 s\n\
             stop agent 5 at 50.25 s, cont after 0.3 s\n\
             kill 20% agents at 80 s\n\
             kill 2 agents at 81 s, restart after 0.05 s\n"
        );
        let back = parse(&text).expect("the printed plan parses");
        assert_eq!(back.len(), plan.len());
        for (a, b) in back.iter().zip(&plan) {
            assert_eq!(
                (a.action, a.target, a.at_s, a.recover_after_s),
                (b.action, b.target, b.at_s, b.recover_after_s)
            );
        }
        assert_eq!(parse(&inline(&back)).expect("inline parses"), back);
        let f = Fault::new(Action::Stop, Target::One(Process::Monitor), 0.1, Some(2.0));
        assert_eq!(f.text, "stop monitor at 0.1 s, cont after 2 s");
    }
}
