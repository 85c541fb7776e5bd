//! The simulated world: the shelf, its items and the bin, the stereo camera's calibration,
//! and the paper's objective metric, collisions counted as contact events.
//!
//! A contact event is the rising edge of one robot link touching one obstacle: a link resting
//! against a board for a second is one collision, not 500. The item the gripper holds moves
//! with it and is no obstacle while held; an item released over the bin is in the bin, which
//! ends a trial.

use std::collections::BTreeSet;

use atmas_proto::layout::shelf_goals;
use atmas_proto::msg::{Cuboid, Goal, GoalId, Pose, Scene, StereoCamera};
use nalgebra::{Isometry3, Vector3};

use crate::kinematics::geometry::{Aabb, Solid};

/// How far beyond the tool point the closing fingertips take hold, m.
const FINGERTIP_REACH: f64 = 0.01;

/// Top of the board the items stand on, m.
const BOARD_TOP: f64 = 0.32;

/// The default shelf: two boards and two side walls, open at the front (x = 0.54 m) facing the
/// robot.
fn shelf() -> Vec<Cuboid> {
    let board = |z: f64| Cuboid {
        center: [0.67, 0.0, z],
        half_extents: [0.13, 0.37, 0.01],
    };
    let wall = |y: f64| Cuboid {
        center: [0.67, y, 0.36],
        half_extents: [0.13, 0.01, 0.36],
    };
    vec![
        board(BOARD_TOP - 0.01),
        board(0.64),
        wall(0.38),
        wall(-0.38),
    ]
}

/// The bin, beside the shelf on the robot's right, open at the top.
fn bin() -> Cuboid {
    Cuboid {
        center: [0.42, -0.55, 0.075],
        half_extents: [0.10, 0.10, 0.075],
    }
}

pub use atmas_proto::layout::default_camera;

/// Where an item is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ItemState {
    /// Standing where it started.
    OnShelf,
    /// In the gripper.
    Held,
    /// Dropped into the bin.
    InBin,
    /// Dropped somewhere else.
    Dropped,
}

/// One item and where it is now.
#[derive(Debug, Clone)]
pub struct Item {
    goal: Goal,
    center: Vector3<f64>,
    state: ItemState,
}

impl Item {
    /// The item as the scene describes it.
    pub fn goal(&self) -> &Goal {
        &self.goal
    }

    /// Its centre now, base frame.
    pub fn center(&self) -> Vector3<f64> {
        self.center
    }

    /// Where it is.
    pub fn state(&self) -> ItemState {
        self.state
    }

    /// Its box now.
    pub fn aabb(&self) -> Aabb {
        Aabb::around(self.center.into(), self.goal.size.map(|s| 0.5 * s))
    }
}

/// What a robot part can touch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Obstacle {
    /// A shelf board or wall, by its index in the scene.
    Shelf(usize),
    /// The bin.
    Bin,
    /// An item not held.
    Item(GoalId),
}

/// A contact that began this step.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Contact {
    /// Index of the link in the chain.
    pub link: usize,
    /// What it touched.
    pub obstacle: Obstacle,
}

/// The shelf world around one robot.
#[derive(Debug, Clone)]
pub struct World {
    robot: String,
    shelf: Vec<Cuboid>,
    bin: Cuboid,
    camera: StereoCamera,
    items: Vec<Item>,
    /// The item held, and its centre in the gripper's frame.
    held: Option<(usize, Vector3<f64>)>,
    touching: BTreeSet<(usize, Obstacle)>,
    collisions: u64,
}

impl World {
    /// The default shelf, items and camera around `robot`.
    pub fn shelf(robot: &str) -> Self {
        let items = shelf_goals()
            .into_iter()
            .map(|goal| Item {
                center: Vector3::from(goal.pose.position),
                goal,
                state: ItemState::OnShelf,
            })
            .collect();
        Self {
            robot: robot.into(),
            shelf: shelf(),
            bin: bin(),
            camera: default_camera(),
            items,
            held: None,
            touching: BTreeSet::new(),
            collisions: 0,
        }
    }

    /// The same world seen by another camera.
    pub fn with_camera(mut self, camera: StereoCamera) -> Self {
        self.camera = camera;
        self
    }

    /// The scene as it is now: items at their current poses.
    pub fn scene(&self) -> Scene {
        Scene {
            robot: self.robot.clone(),
            goals: self
                .items
                .iter()
                .map(|i| Goal {
                    pose: Pose {
                        position: i.center.into(),
                        ..i.goal.pose
                    },
                    ..i.goal.clone()
                })
                .collect(),
            shelf: self.shelf.clone(),
            bin: self.bin,
            camera: self.camera,
        }
    }

    /// The items.
    pub fn items(&self) -> &[Item] {
        &self.items
    }

    /// The item `goal`.
    pub fn item(&self, goal: GoalId) -> Option<&Item> {
        self.items.iter().find(|i| i.goal.id == goal)
    }

    /// The bin's box.
    pub fn bin(&self) -> Aabb {
        Aabb::of(&self.bin)
    }

    /// The camera calibration.
    pub fn camera(&self) -> &StereoCamera {
        &self.camera
    }

    /// Contact events so far.
    pub fn collisions(&self) -> u64 {
        self.collisions
    }

    /// The item held, if any.
    pub fn holding(&self) -> Option<GoalId> {
        self.held.map(|(i, _)| self.items[i].goal.id)
    }

    /// The items in the bin.
    pub fn in_bin(&self) -> Vec<GoalId> {
        self.items
            .iter()
            .filter(|i| i.state == ItemState::InBin)
            .map(|i| i.goal.id)
            .collect()
    }

    /// Every obstacle and its box, the held item excluded.
    pub fn obstacles(&self) -> impl Iterator<Item = (Obstacle, Aabb)> + '_ {
        let shelf = self
            .shelf
            .iter()
            .enumerate()
            .map(|(i, c)| (Obstacle::Shelf(i), Aabb::of(c)));
        let items = self
            .items
            .iter()
            .filter(|i| matches!(i.state, ItemState::OnShelf | ItemState::Dropped))
            .map(|i| (Obstacle::Item(i.goal.id), i.aabb()));
        shelf
            .chain(std::iter::once((Obstacle::Bin, Aabb::of(&self.bin))))
            .chain(items)
    }

    /// Moves the held item with the gripper at `tcp` and counts the contacts that began, given
    /// the robot's collision bodies now.
    pub fn step(&mut self, tcp: &Isometry3<f64>, bodies: &[(usize, Solid)]) -> Vec<Contact> {
        if let Some((index, offset)) = self.held {
            self.items[index].center = (tcp * nalgebra::Point3::from(offset)).coords;
        }
        let mut now = BTreeSet::new();
        for (obstacle, aabb) in self.obstacles() {
            for &(link, ref solid) in bodies {
                if solid.touches(&aabb) {
                    now.insert((link, obstacle));
                }
            }
        }
        let began: Vec<Contact> = now
            .difference(&self.touching)
            .map(|&(link, obstacle)| Contact { link, obstacle })
            .collect();
        self.collisions += began.len() as u64;
        self.touching = now;
        began
    }

    /// Closes the gripper at `tcp`: takes the item within the fingertips' reach of the tool
    /// point, if any.
    pub fn grasp(&mut self, tcp: &Isometry3<f64>) -> Option<GoalId> {
        if self.held.is_some() {
            return self.holding();
        }
        let point = tcp.translation.vector;
        let index = self.items.iter().position(|i| {
            matches!(i.state, ItemState::OnShelf | ItemState::Dropped)
                && i.aabb().inflated(FINGERTIP_REACH).contains(&point)
        })?;
        let item = &mut self.items[index];
        item.state = ItemState::Held;
        let offset = tcp.inverse_transform_point(&nalgebra::Point3::from(item.center));
        self.held = Some((index, offset.coords));
        Some(item.goal.id)
    }

    /// Opens the gripper: the held item drops straight down, into the bin if it is above it.
    /// Returns the item and where it ended.
    pub fn release(&mut self) -> Option<(GoalId, ItemState)> {
        let (index, _) = self.held.take()?;
        let bin = self.bin();
        let item = &mut self.items[index];
        let c = item.center;
        let over_bin = c.x >= bin.min.x && c.x <= bin.max.x && c.y >= bin.min.y && c.y <= bin.max.y;
        let floor = if over_bin { bin.min.z } else { 0.0 };
        item.center.z = floor + 0.5 * item.goal.size[2];
        item.state = if over_bin {
            ItemState::InBin
        } else {
            ItemState::Dropped
        };
        Some((item.goal.id, item.state))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinematics::geometry::Shape;
    use nalgebra::{Translation3, UnitQuaternion};

    fn ball(at: [f64; 3]) -> (usize, Solid) {
        (
            4,
            Solid {
                shape: Shape::Sphere { radius: 0.02 },
                pose: Isometry3::from_parts(
                    Translation3::from(Vector3::from(at)),
                    UnitQuaternion::identity(),
                ),
            },
        )
    }

    #[test]
    fn a_contact_held_for_many_steps_is_one_collision() {
        let mut world = World::shelf("r1");
        let tcp = Isometry3::identity();
        let on_board = ball([0.60, 0.11, BOARD_TOP + 0.01]);
        assert!(world.step(&tcp, &[ball([0.3, 0.0, 0.5])]).is_empty());
        let began = world.step(&tcp, &[on_board]);
        assert_eq!(
            began,
            vec![Contact {
                link: 4,
                obstacle: Obstacle::Shelf(0)
            }]
        );
        for _ in 0..100 {
            assert!(world.step(&tcp, &[on_board]).is_empty());
        }
        world.step(&tcp, &[ball([0.3, 0.0, 0.5])]);
        world.step(&tcp, &[on_board]);
        assert_eq!(world.collisions(), 2);
    }

    #[test]
    fn a_held_item_moves_with_the_gripper_and_lands_in_the_bin() {
        let mut world = World::shelf("r1");
        let bottle = world.item(2).expect("the bottle").center();
        let tcp = Isometry3::from_parts(Translation3::from(bottle), UnitQuaternion::identity());
        assert_eq!(world.grasp(&tcp), Some(2));
        // Held, the bottle is no obstacle: a body at its old place touches nothing.
        assert!(world.step(&tcp, &[ball(bottle.into())]).is_empty());
        let bin = world.bin().center();
        let above = Isometry3::from_parts(
            Translation3::new(bin.x, bin.y, 0.4),
            UnitQuaternion::identity(),
        );
        world.step(&above, &[]);
        assert!((world.item(2).expect("the bottle").center().z - 0.4).abs() < 1e-12);
        assert_eq!(world.release(), Some((2, ItemState::InBin)));
        assert_eq!(world.in_bin(), vec![2]);
        assert_eq!(world.holding(), None);
    }

    #[test]
    fn nothing_is_grasped_from_empty_air_and_a_drop_outside_the_bin_is_not_in_it() {
        let mut world = World::shelf("r1");
        assert_eq!(world.grasp(&Isometry3::identity()), None);
        let can = world.item(3).expect("the can").center();
        let tcp = Isometry3::from_parts(Translation3::from(can), UnitQuaternion::identity());
        assert_eq!(world.grasp(&tcp), Some(3));
        world.step(&Isometry3::translation(0.3, 0.3, 0.5), &[]);
        assert_eq!(world.release(), Some((3, ItemState::Dropped)));
        assert!(world.in_bin().is_empty());
    }

    #[test]
    fn the_scene_validates_and_shows_the_items_where_they_stand() {
        let world = World::shelf("r1");
        let scene = world.scene();
        atmas_proto::wire::encode(&scene).expect("a valid scene");
        for item in &scene.goals {
            let bottom = item.pose.position[2] - 0.5 * item.size[2];
            assert!((bottom - BOARD_TOP).abs() < 1e-12, "{} floats", item.name);
        }
    }
}
