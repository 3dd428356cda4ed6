//! `ReportEvaluation` over real gRPC on loopback TCP: a consistent evaluation is stored, and every
//! inconsistent, out-of-range, oversize or unknown one gets INVALID_ARGUMENT naming what was
//! wrong, with nothing stored.

use std::time::Duration;

use proto::learner::v1::learner_client::LearnerClient;
use proto::learner::v1::{Evaluation, GetStatusRequest, LevelResult, SlSplit};
use tonic::Code;
use tonic::transport::Channel;

async fn serve(state: learner::LearnerState) -> LearnerClient<Channel> {
    let listener = transport::Listen::bind("127.0.0.1:0".parse().expect("addr"))
        .await
        .expect("bind");
    let addr = listener.local_addr().expect("addr");
    tokio::spawn(async move {
        let endpoint = learner::LearnerEndpoint::new(state).await;
        endpoint.ready().await;
        let security = transport::ServerSecurity::insecure();
        endpoint
            .serve(listener, &security, std::future::pending())
            .await
    });
    let ch = Channel::from_shared(format!("http://{addr}"))
        .expect("uri")
        .connect_timeout(Duration::from_secs(5))
        .connect()
        .await
        .expect("connects");
    LearnerClient::new(ch)
}

/// 10 episodes, 6 successes; the box test calls 4 feasible (all 4 solved, 2 of the other 6), the
/// physical test none.
fn level(name: &str) -> LevelResult {
    LevelResult {
        level: name.into(),
        episodes: 10,
        success: 0.6,
        mean_length: 31.5,
        sl_box: Some(SlSplit {
            feasible_episodes: 4,
            feasible: 0.4,
            success_sl: Some(1.0),
            success_no_sl: Some(2.0 / 6.0),
        }),
        sl_physical: Some(SlSplit {
            feasible_episodes: 0,
            feasible: 0.0,
            success_sl: None,
            success_no_sl: Some(0.6),
        }),
    }
}

fn good() -> Evaluation {
    Evaluation {
        learner_step: 100,
        weights_version: 1,
        levels: vec![level("easy"), level("medium"), level("hard")],
        r#final: false,
    }
}

#[tokio::test]
async fn evaluations_are_checked_and_refusals_store_nothing() {
    let state = learner::LearnerState::new().with_levels(["easy", "medium", "hard"]);
    state.hub.publish(100, vec![1, 2, 3]);
    let mut c = serve(state).await;
    c.report_evaluation(good())
        .await
        .expect("a consistent one is stored");

    type Edit = Box<dyn Fn(&mut Evaluation)>;
    let first = |f: fn(&mut LevelResult)| -> Edit { Box::new(move |e| f(&mut e.levels[0])) };
    let cases: Vec<(&str, Edit, &str)> = vec![
        ("no levels", Box::new(|e| e.levels.clear()), "no levels"),
        (
            "too many levels",
            Box::new(|e| e.levels = (0..17).map(|i| level(&format!("l{i}"))).collect()),
            "17 levels, more than 16",
        ),
        (
            "an unknown level",
            first(|l| l.level = "bogus".into()),
            "\"bogus\" is not one this run evaluates (easy, medium, hard)",
        ),
        (
            "an oversize name",
            first(|l| l.level = "x".repeat(300)),
            "name of 300 bytes",
        ),
        (
            "an empty name",
            first(|l| l.level.clear()),
            "name of 0 bytes",
        ),
        (
            "a level twice",
            Box::new(|e| e.levels[1] = level("easy")),
            "easy is reported twice",
        ),
        (
            "weights never published",
            Box::new(|e| e.weights_version = 2),
            "weights version 2, but this learner has published versions 1..=1",
        ),
        (
            "weights version 0",
            Box::new(|e| e.weights_version = 0),
            "weights version 0",
        ),
        ("no episodes", first(|l| l.episodes = 0), "episodes = 0"),
        (
            "too many episodes",
            first(|l| l.episodes = 20_000_000),
            "episodes = 20000000",
        ),
        (
            "a NaN success",
            first(|l| l.success = f64::NAN),
            "success = NaN is not a fraction",
        ),
        (
            "a success above 1",
            first(|l| l.success = 1.5),
            "success = 1.5 is not a fraction",
        ),
        (
            "a success that is no whole count",
            first(|l| l.success = 0.55),
            "success = 0.55 is not a whole number of its 10 episodes",
        ),
        (
            "a missing split",
            first(|l| l.sl_physical = None),
            "sl_physical is missing",
        ),
        (
            "more feasible than episodes",
            first(|l| {
                if let Some(s) = l.sl_box.as_mut() {
                    s.feasible_episodes = 11;
                }
            }),
            "sl_box.feasible_episodes = 11 exceeds its 10 episodes",
        ),
        (
            "a feasible fraction that contradicts its count",
            first(|l| {
                if let Some(s) = l.sl_box.as_mut() {
                    s.feasible = 0.5;
                }
            }),
            "sl_box.feasible = 0.5 but feasible_episodes / episodes = 4 / 10",
        ),
        (
            "an infinite feasible fraction",
            first(|l| {
                if let Some(s) = l.sl_box.as_mut() {
                    s.feasible = f64::INFINITY;
                }
            }),
            "sl_box.feasible = inf is not a fraction",
        ),
        (
            "a success on a side without episodes",
            first(|l| {
                if let Some(s) = l.sl_physical.as_mut() {
                    s.success_sl = Some(0.0);
                }
            }),
            "sl_physical.success_sl = 0, but that side has no episodes",
        ),
        (
            "no success on a side with episodes",
            first(|l| {
                if let Some(s) = l.sl_box.as_mut() {
                    s.success_no_sl = None;
                }
            }),
            "sl_box.success_no_sl is missing, but that side has 6 episodes",
        ),
        (
            "a split that disagrees with the total",
            first(|l| {
                if let Some(s) = l.sl_box.as_mut() {
                    s.success_no_sl = Some(3.0 / 6.0);
                }
            }),
            "sl_box splits 7 successes, but success = 0.6 is 6 of 10 episodes",
        ),
        (
            "a negative mean length",
            first(|l| l.mean_length = -1.0),
            "mean_length = -1",
        ),
    ];
    for (what, edit, expect) in cases {
        let mut e = good();
        e.learner_step = 999; // a refused report must not replace the stored one
        edit(&mut e);
        let st = c
            .report_evaluation(e)
            .await
            .expect_err(&format!("{what} is refused"));
        assert_eq!(st.code(), Code::InvalidArgument, "{what}: {st:?}");
        assert!(st.message().contains(expect), "{what}: {}", st.message());
        assert!(
            st.message().contains("not stored"),
            "{what}: {}",
            st.message()
        );
        let stored = c
            .get_status(GetStatusRequest {})
            .await
            .expect("status")
            .into_inner()
            .latest_evaluation
            .expect("the first one is still stored");
        assert_eq!(stored, good(), "{what} changed what was stored");
    }
}
