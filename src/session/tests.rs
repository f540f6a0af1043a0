//! Unit tests of the command language and the checkpoint-free parts of the session (the
//! session's behaviour on real checkpoints is tested in `tests/session.rs`).

use super::*;
use crate::env::babyai::Level;
use crate::eval::MapNorm;
use proptest::prelude::*;
use std::path::PathBuf;

fn err(line: &str) -> ParseError {
    parse(line).expect_err(line)
}

#[test]
fn parses_every_form_of_the_table() {
    let cases: &[(&str, Command)] = &[
        (
            "load checkpoint runs/a/ckpt",
            Command::LoadCheckpoint("runs/a/ckpt".into()),
        ),
        ("LOAD Data 'my data'", Command::LoadData("my data".into())),
        ("level GoToSeq", Command::Level(Level::GoToSeq)),
        (
            "level BabyAI-BossLevel-v0",
            Command::Level(Level::BossLevel),
        ),
        ("seed 42", Command::Seed(42)),
        (
            "instr \"go to the red ball\"",
            Command::Instr(Some("go to the red ball".into())),
        ),
        (
            "instr go  to the red ball",
            Command::Instr(Some("go to the red ball".into())),
        ),
        (
            "instruction 'pick up \"it\"'",
            Command::Instr(Some("pick up \"it\"".into())),
        ),
        ("instr", Command::Instr(None)),
        ("reset", Command::Reset),
        ("step", Command::Step(1)),
        ("step 25", Command::Step(25)),
        ("run", Command::Run),
        ("sampler", Command::Sampler(None)),
        (
            "sampler ddim 5",
            Command::Sampler(Some(SamplerChoice::Ddim(5))),
        ),
        ("sampler DDPM", Command::Sampler(Some(SamplerChoice::Ddpm))),
        (
            "sampler default",
            Command::Sampler(Some(SamplerChoice::Default)),
        ),
        ("episode 7", Command::Episode(EpisodeTarget::Index(7))),
        ("ep next", Command::Episode(EpisodeTarget::Next)),
        ("episode prev", Command::Episode(EpisodeTarget::Prev)),
        ("frame 3", Command::Frame(FrameTarget::At(3))),
        ("frame +2", Command::Frame(FrameTarget::By(2))),
        ("frame -10", Command::Frame(FrameTarget::By(-10))),
        ("frame first", Command::Frame(FrameTarget::First)),
        ("frame last", Command::Frame(FrameTarget::Last)),
        ("show episode", Command::Show(Focus::Episode)),
        ("codebook", Command::Codebook(None)),
        ("cb rollout", Command::Codebook(Some(CodeSource::Rollout))),
        ("skills", Command::Skills),
        ("recon", Command::Recon(ReconScope::Frame)),
        ("recon frame", Command::Recon(ReconScope::Frame)),
        ("RECON all", Command::Recon(ReconScope::All)),
        ("map", Command::Map),
        ("code 7", Command::Code(7)),
        ("CODE 0", Command::Code(0)),
        (
            "export heatmap out/map.png",
            Command::ExportHeatmap {
                path: "out/map.png".into(),
                norm: MapNorm::PerCode,
            },
        ),
        (
            "export heatmap m.png raw",
            Command::ExportHeatmap {
                path: "m.png".into(),
                norm: MapNorm::Raw,
            },
        ),
        (
            "export codebook c.png",
            Command::ExportCodebook("c.png".into()),
        ),
        (
            "save snapshot s.jsonl.gz",
            Command::SaveSnapshot("s.jsonl.gz".into()),
        ),
        ("status", Command::Status),
        ("help", Command::Help(None)),
        ("help ep", Command::Help(Some("episode".into()))),
        ("? recon", Command::Help(Some("recon".into()))),
        ("exit", Command::Quit),
        ("  quit  ", Command::Quit),
    ];
    for (line, want) in cases {
        assert_eq!(
            &parse(line).unwrap_or_else(|e| panic!("{line}: {e}")),
            want,
            "{line}"
        );
    }
}

#[test]
fn errors_name_the_problem_and_the_closest_word() {
    let e = err("stpe 3");
    assert_eq!(e.suggestion.as_deref(), Some("step"));
    assert!(
        e.to_string()
            .contains("unknown command 'stpe'; did you mean 'step'?"),
        "{e}"
    );
    let e = err("load chekpoint x");
    assert_eq!(e.suggestion.as_deref(), Some("checkpoint"));
    assert!(
        e.to_string()
            .contains("usage: load checkpoint PATH | load data PATH"),
        "{e}"
    );
    let e = err("level gotoseq");
    assert_eq!(e.suggestion.as_deref(), Some("GoToSeq"));
    let e = err("export heatmap a.png per-cod");
    assert_eq!(e.suggestion.as_deref(), Some("per-code"));
    assert!(err("step 0").to_string().contains("between 1 and"));
    assert!(err("step -1")
        .to_string()
        .contains("non-negative whole number"));
    assert!(err("step 2 3")
        .to_string()
        .contains("unexpected argument '3'"));
    assert!(err("sampler ddim")
        .to_string()
        .contains("missing the DDIM step count"));
    assert!(err("seed x").to_string().contains("the seed must be"));
    assert!(err("instr \"go to").to_string().contains("unterminated"));
    assert!(err("instr \"\"").to_string().contains("empty"));
    assert!(err("load data").to_string().contains("missing PATH"));
    assert!(err("").to_string().contains("empty command"));
    assert!(err("frame soon").to_string().contains("is not a frame"));
    assert!(err("episode nxt").suggestion.as_deref() == Some("next"));
    assert!(err("\"a\"b")
        .to_string()
        .contains("right after a quoted word"));
    assert_eq!(err("help stpe").suggestion.as_deref(), Some("step"));
}

#[test]
fn help_comes_from_the_table() {
    let all = help_text(None).join("\n");
    for c in COMMANDS {
        for f in c.forms {
            assert!(all.contains(f.usage), "{}", f.usage);
            assert!(all.contains(f.summary), "{}", f.summary);
        }
    }
    let step = help_text(Some("step")).join("\n");
    assert!(
        step.contains("step [N]") && step.contains("Stops early"),
        "{step}"
    );
    assert!(help_text(Some("q")).join("\n").contains("quit"));
}

#[test]
fn completion_offers_commands_keywords_levels_and_paths() {
    assert_eq!(complete("lo"), vec!["load"]);
    assert_eq!(complete("load "), vec!["load checkpoint", "load data"]);
    assert_eq!(complete("load c"), vec!["load checkpoint"]);
    assert_eq!(
        complete("sampler d"),
        vec!["sampler ddim", "sampler ddpm", "sampler default"]
    );
    assert_eq!(
        complete("export heatmap x.png per"),
        vec![
            "export heatmap x.png per-code",
            "export heatmap x.png per-word"
        ]
    );
    assert_eq!(complete("level GoToSeqS"), vec!["level GoToSeqS5R2"]);
    assert_eq!(complete("help st"), vec!["help status", "help step"]);
    assert_eq!(complete("episode n"), vec!["episode next"]);
    assert!(complete("zzz").is_empty());
    assert!(complete("quit ").is_empty());
    let all = complete("");
    assert_eq!(all.len(), COMMANDS.len());
    // Paths, quoted when they hold spaces.
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("ckpt dir")).unwrap();
    std::fs::write(dir.path().join("ckpt.txt"), "").unwrap();
    let base = dir.path().display().to_string();
    let got = complete(&format!("load checkpoint {base}/ck"));
    assert_eq!(
        got,
        vec![
            format!("load checkpoint \"{base}/ckpt dir/\""),
            format!("load checkpoint {base}/ckpt.txt"),
        ]
    );
}

#[test]
fn quoting_round_trips_through_the_tokenizer() {
    for w in [
        "plain",
        "two words",
        "",
        "a\"b",
        "\"q\"",
        "back\\slash",
        "#hash",
        "'s",
        "tab\there",
    ] {
        assert_eq!(tokenize(&quote(w)).unwrap(), vec![w.to_string()], "{w:?}");
    }
    assert!(is_comment("  # note") && is_comment("   ") && !is_comment("step # not a comment"));
}

fn path_strategy() -> impl Strategy<Value = PathBuf> {
    "[ -~]{0,24}".prop_map(PathBuf::from)
}

fn command_strategy() -> impl Strategy<Value = Command> {
    let level = proptest::sample::select(Level::ALL.to_vec());
    let norm = proptest::sample::select(MapNorm::ALL.to_vec());
    let name = proptest::sample::select(
        COMMANDS
            .iter()
            .map(|c| c.name.to_string())
            .collect::<Vec<_>>(),
    );
    prop_oneof![
        path_strategy().prop_map(Command::LoadCheckpoint),
        path_strategy().prop_map(Command::LoadData),
        level.prop_map(Command::Level),
        any::<u64>().prop_map(Command::Seed),
        proptest::option::of("[ -~\t]{0,40}[!-~][ -~]{0,5}").prop_map(Command::Instr),
        Just(Command::Reset),
        (1..=MAX_STEP_COUNT).prop_map(Command::Step),
        Just(Command::Run),
        prop_oneof![
            Just(None),
            Just(Some(SamplerChoice::Ddpm)),
            Just(Some(SamplerChoice::Default)),
            (1..=MAX_DDIM_STEPS).prop_map(|n| Some(SamplerChoice::Ddim(n))),
        ]
        .prop_map(Command::Sampler),
        prop_oneof![
            any::<usize>().prop_map(EpisodeTarget::Index),
            Just(EpisodeTarget::Next),
            Just(EpisodeTarget::Prev),
        ]
        .prop_map(Command::Episode),
        prop_oneof![
            any::<usize>().prop_map(FrameTarget::At),
            (-(u32::MAX as i64)..=u32::MAX as i64).prop_map(FrameTarget::By),
            Just(FrameTarget::First),
            Just(FrameTarget::Last),
        ]
        .prop_map(Command::Frame),
        prop_oneof![Just(Focus::Rollout), Just(Focus::Episode)].prop_map(Command::Show),
        proptest::option::of(prop_oneof![
            Just(CodeSource::Data),
            Just(CodeSource::Rollout)
        ])
        .prop_map(Command::Codebook),
        Just(Command::Skills),
        prop_oneof![Just(ReconScope::Frame), Just(ReconScope::All)].prop_map(Command::Recon),
        Just(Command::Map),
        Just(Command::Context),
        any::<u32>().prop_map(Command::Code),
        (path_strategy(), norm).prop_map(|(path, norm)| Command::ExportHeatmap { path, norm }),
        path_strategy().prop_map(Command::ExportCodebook),
        (1usize..=crate::session::MAX_EMBEDDING_SAMPLE).prop_map(Command::Embedding),
        path_strategy().prop_map(Command::ExportEmbedding),
        path_strategy().prop_map(Command::Compare),
        path_strategy().prop_map(Command::ExportCompare),
        path_strategy().prop_map(Command::SaveSnapshot),
        Just(Command::Status),
        proptest::option::of(name).prop_map(Command::Help),
        Just(Command::Quit),
    ]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    /// The printed form of every command parses back to it.
    #[test]
    fn printed_commands_parse_back(cmd in command_strategy()) {
        let line = cmd.to_string();
        let back = parse(&line);
        prop_assert_eq!(back.as_ref().ok(), Some(&cmd), "{} -> {:?}", line, back);
    }

    /// Arbitrary input never panics the parser or the completer, and a parse error always says
    /// something.
    #[test]
    fn arbitrary_lines_never_panic(line in "\\PC{0,60}") {
        match parse(&line) {
            Ok(cmd) => { let _ = cmd.to_string(); }
            Err(e) => prop_assert!(!e.to_string().is_empty()),
        }
        let _ = complete(&line);
    }

    /// Lines made of command words and junk: still no panic.
    #[test]
    fn command_like_lines_never_panic(
        name in proptest::sample::select(COMMANDS.iter().map(|c| c.name).collect::<Vec<_>>()),
        args in proptest::collection::vec("[a-z0-9+\\-\"'. ]{0,8}", 0..4),
    ) {
        let line = format!("{name} {}", args.join(" "));
        let _ = parse(&line);
        let _ = complete(&line);
    }
}

#[test]
fn a_fresh_session_is_usable_without_anything_loaded() {
    let mut s = Session::new();
    let v = s.view();
    assert_eq!(v.level, "GoToSeq");
    assert!(v
        .frame
        .as_ref()
        .is_some_and(|f| f.width == 22 && f.height == 22));
    for (line, needle) in [
        ("step", "no checkpoint loaded"),
        ("run", "no checkpoint loaded"),
        ("episode 0", "no dataset loaded"),
        ("codebook", "needs a checkpoint"),
        ("recon", "needs a checkpoint"),
        ("map", "needs a checkpoint"),
        ("show episode", "no dataset episode"),
        ("frame 5", "does not exist"),
        (
            "load checkpoint /nonexistent/ckpt",
            "no such file or folder",
        ),
        ("load data /nonexistent/data", "/nonexistent/data"),
        ("save snapshot x.txt", "must end in .jsonl"),
        ("export codebook x.jpg", "must end in .png"),
        ("frobnicate", "unknown command"),
    ] {
        let o = s.apply_line(line);
        assert!(!o.is_ok(), "{line}");
        assert!(o.text().contains(needle), "{line}: {}", o.text());
        assert_eq!(o.to_json()["ok"], false);
    }
    // Still usable: level, seed, instruction, frames, status, help.
    for line in [
        "level GoToLocal",
        "seed 3",
        "instr \"go to the red ball\"",
        "frame first",
        "status",
        "help",
        "sampler ddim 3",
        "instr",
    ] {
        let o = s.apply_line(line);
        assert!(o.is_ok(), "{line}: {}", o.text());
    }
    assert_eq!(s.level(), Level::GoToLocal);
    assert_eq!(s.seed(), 3);
    assert_eq!(s.instruction(), None);
    assert_eq!(s.sampler_name(), "DDIM-3");
    assert!(s.apply_line("# a comment").is_ok());
    assert!(s.apply_line("quit").is_ok() && s.quit_requested());
    // Every outcome was logged (comments are not).
    assert_eq!(s.log().len(), 22);
}

#[test]
fn snapshots_are_written_and_unwritable_paths_are_errors() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Session::new();
    let p = dir.path().join("level.jsonl");
    let o = s.apply_line(&format!("save snapshot {}", quote(&p.to_string_lossy())));
    assert!(o.is_ok(), "{}", o.text());
    let recs = crate::env::babyai::snapshot::read_records(&p).unwrap();
    assert_eq!(recs.len(), 1);
    assert_eq!(recs[0].record.seed, 0);
    assert_eq!(recs[0].record.mission, s.rollout().mission());
    let o = s.apply_line("save snapshot /nonexistent-dir/x.jsonl");
    assert!(
        !o.is_ok() && o.text().contains("cannot write"),
        "{}",
        o.text()
    );
}

#[test]
fn skill_runs_collapse_repeats() {
    let runs = skill_runs(&[Some(1), Some(1), Some(2), None, Some(2), Some(3)]);
    assert_eq!(
        runs,
        vec![
            SkillRun {
                skill: 1,
                start: 0,
                len: 2
            },
            SkillRun {
                skill: 2,
                start: 2,
                len: 1
            },
            SkillRun {
                skill: 2,
                start: 4,
                len: 1
            },
            SkillRun {
                skill: 3,
                start: 5,
                len: 1
            },
        ]
    );
}
