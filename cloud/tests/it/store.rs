//! The store on real redb files: a retried demonstration gets its original receipt, across a
//! reopening too, and learning read before a rollback cannot undo it.

use atmas_cloud::Error;
use atmas_cloud::library::{self, LearnSettings};
use atmas_cloud::reach::ReachModel;
use atmas_cloud::store::Store;
use atmas_proto::layout::shelf_goals;
use atmas_proto::msg::{Demonstration, TimedPoint};

fn demo(id: &str, goal: u32, end_x: f64) -> Demonstration {
    Demonstration {
        id: id.into(),
        goal,
        operator: "tester".into(),
        samples: (0..20)
            .map(|i| {
                let s = f64::from(i) / 19.0;
                TimedPoint {
                    t: s,
                    p: [0.3 + (end_x - 0.3) * s, 0.0, 0.4],
                }
            })
            .collect(),
    }
}

#[test]
fn a_retry_gets_its_original_receipt_also_after_reopening() {
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("lib.redb");
    let (a, b) = (demo("a", 1, 0.6), demo("b", 1, 0.62));
    {
        let store = Store::open(&path).expect("opens");
        let first = store.add_demo(&a).expect("stored");
        assert_eq!((first.stored_for_goal, first.new), (1, true));
        let second = store.add_demo(&b).expect("stored");
        assert_eq!((second.stored_for_goal, second.new), (2, true));
        let retry = store.add_demo(&a).expect("a retry is answered");
        assert_eq!(
            (retry.stored_for_goal, retry.new),
            (1, false),
            "the first answer, not the goal's count now"
        );
        let changed = demo("a", 1, 0.7);
        assert!(matches!(
            store.add_demo(&changed),
            Err(Error::DuplicateDemo(id)) if id == "a"
        ));
        assert_eq!(store.demo_count(Some(1)).expect("count"), 2);
    }
    let store = Store::open(&path).expect("reopens");
    assert_eq!(store.add_demo(&a).expect("retry").stored_for_goal, 1);
    assert_eq!(store.add_demo(&b).expect("retry").stored_for_goal, 2);
    assert_eq!(
        store.demo_count(None).expect("count"),
        2,
        "nothing stored twice"
    );
    let c = store.add_demo(&demo("c", 1, 0.64)).expect("stored");
    assert_eq!((c.stored_for_goal, c.new), (3, true));
}

#[test]
fn learning_read_before_a_rollback_is_not_stored_after_it() {
    let dir = tempfile::tempdir().expect("temp dir");
    let store = Store::open(&dir.path().join("lib.redb")).expect("opens");
    let settings = LearnSettings {
        rollout_steps: 50,
        ..LearnSettings::default()
    };
    store
        .add_demos(&ReachModel::new(1).demonstrations(&shelf_goals(), 2))
        .expect("seeded");
    // Versions 1 and 2 through the learner's path.
    for _ in 0..2 {
        let s = store.snapshot().expect("snapshot");
        let lib = library::learn("pick", s.next_version, 0, &s.demos, &settings).expect("learns");
        store.add_learned(&lib, s.rollbacks).expect("stored");
    }
    assert_eq!(store.current_version().expect("current"), Some(2));

    // A learner reads, a rollback comes, the learner finishes.
    let read = store.snapshot().expect("snapshot");
    let (rolled, made) = store.rollback(1).expect("rolls back");
    assert_eq!((rolled.version, made), (1, 1));
    let stale =
        library::learn("pick", read.next_version, 0, &read.demos, &settings).expect("learns");
    assert!(matches!(
        store.add_learned(&stale, read.rollbacks),
        Err(Error::Superseded { version: 3 })
    ));
    assert_eq!(
        store.current_version().expect("current"),
        Some(1),
        "the rollback stands"
    );
    assert_eq!(
        store.versions().expect("versions").len(),
        2,
        "no torn version 3"
    );

    // Learning that reads after the rollback is stored.
    let fresh = store.snapshot().expect("snapshot");
    assert_eq!(fresh.rollbacks, 1);
    let lib =
        library::learn("pick", fresh.next_version, 0, &fresh.demos, &settings).expect("learns");
    store.add_learned(&lib, fresh.rollbacks).expect("stored");
    assert_eq!(store.current_version().expect("current"), Some(3));
    assert!(matches!(store.rollback(9), Err(Error::NoSuchVersion(9))));
    assert_eq!(
        store.rollbacks().expect("count"),
        1,
        "a failed rollback is not counted"
    );
}
