//! The simulated camera's renderer: one eye's view of the shelf, its items, the bin and the
//! arm, rasterised with a depth buffer into an RGB8 image.
//!
//! Boxes and the sides of capsules are triangles, filled row by row between their edges;
//! spheres, and the capsules' rounded ends, are drawn as shaded discs with the depth of the
//! sphere's surface at each pixel. The floor, the shelf and the bin do not move, so they are
//! drawn once per eye, depths included, and each frame starts from them, restored only where
//! the last frame drew over them. Pixels
//! follow [`atmas_proto::camera`]: pixel (i, j) is sampled at its centre (i + 0.5, j + 0.5), so
//! a rendered point lies where `project` puts it.

use std::ops::Range;

use atmas_proto::msg::{Cuboid, Eye, GoalId, Scene, StereoCamera};
use nalgebra::{Isometry3, Point3, Translation3, Vector3};

use crate::kinematics::geometry::{Shape, Solid};
use crate::kinematics::pose::isometry;

/// The arm's bodies.
pub(crate) const ARM: [u8; 3] = [208, 208, 212];
/// Shelf boards and walls.
const WOOD: [u8; 3] = [176, 130, 84];
/// The bin.
const BIN: [u8; 3] = [70, 96, 150];
/// The two floor tiles of the checkerboard, which lets the operator judge distances.
const FLOOR: [[u8; 3]; 2] = [[92, 94, 98], [112, 114, 118]];
/// Whatever the floor does not cover.
const SKY: [u8; 3] = [170, 188, 210];
/// Side of a floor tile, m.
const TILE_M: f64 = 0.25;

/// Items by goal id, starting with id 1: box red, bottle green, can blue, then the other
/// saturated hues.
const ITEMS: [[u8; 3]; 6] = [
    [220, 30, 30],
    [30, 200, 40],
    [30, 60, 230],
    [230, 210, 20],
    [210, 30, 210],
    [20, 210, 210],
];

/// The colour item `goal` is painted (before shading).
pub(crate) fn item_colour(goal: GoalId) -> [u8; 3] {
    ITEMS[goal.wrapping_sub(1) as usize % ITEMS.len()]
}

/// Towards the light in the base frame: above, behind the robot and to its left, so that tops
/// are brightest, the fronts the camera sees next and the sides differ from each other.
const LIGHT: [f64; 3] = [-0.45, 0.3, 1.0];
/// Brightness of a face turned away from the light; a face turned to it gets 1.
const AMBIENT: f32 = 0.45;
const DIFFUSE: f32 = 1.0 - AMBIENT;
/// Geometry closer to the eye than this is cut off, m.
const NEAR_M: f32 = 0.02;
/// Sides of the prism that stands for a capsule's cylinder.
const CYLINDER_SIDES: usize = 12;

/// A corner in the eye's optical frame, with its brightness.
#[derive(Debug, Clone, Copy)]
struct Vertex {
    p: Vector3<f32>,
    shade: f32,
}

/// A corner on the image: pixel coordinates, inverse depth and brightness, all of which vary
/// linearly across a triangle's image.
#[derive(Debug, Clone, Copy)]
struct Screen {
    x: f32,
    y: f32,
    inv_z: f32,
    shade: f32,
}

/// The barycentric weight of the corner opposite the edge `from`–`to`: the signed area of the
/// triangle a point makes with the edge over the whole triangle's, linear in x and y.
#[derive(Debug, Clone, Copy)]
struct Edge {
    from_x: f32,
    from_y: f32,
    step_x: f32,
    step_y: f32,
}

impl Edge {
    fn new(from: &Screen, to: &Screen, inv_area: f32) -> Self {
        Self {
            from_x: from.x,
            from_y: from.y,
            step_x: -(to.y - from.y) * inv_area,
            step_y: (to.x - from.x) * inv_area,
        }
    }

    fn at(&self, x: f32, y: f32) -> f32 {
        self.step_x * (x - self.from_x) + self.step_y * (y - self.from_y)
    }
}

/// A quantity that varies linearly over a triangle's image, as the corners' weights do.
#[derive(Debug, Clone, Copy)]
struct Plane {
    /// Its value at pixel coordinates (0, 0).
    at_origin: f32,
    dx: f32,
    dy: f32,
}

impl Plane {
    /// The quantity that is `corners` at the corners opposite `edges`.
    fn new(edges: &[Edge; 3], corners: [f32; 3]) -> Self {
        let mut plane = Self {
            at_origin: 0.0,
            dx: 0.0,
            dy: 0.0,
        };
        for (e, v) in edges.iter().zip(corners) {
            plane.at_origin += e.at(0.0, 0.0) * v;
            plane.dx += e.step_x * v;
            plane.dy += e.step_y * v;
        }
        plane
    }

    fn at(&self, x: f32, y: f32) -> f32 {
        self.at_origin + self.dx * x + self.dy * y
    }
}

/// One eye's renderer, with its image and depth buffers kept from frame to frame.
#[derive(Debug)]
pub(crate) struct Renderer {
    width: usize,
    height: usize,
    fx: f32,
    fy: f32,
    cx: f32,
    cy: f32,
    /// Base frame to this eye's optical frame.
    to_eye: Isometry3<f64>,
    /// Towards the light, optical frame.
    light: Vector3<f32>,
    floor: Vec<u8>,
    /// The shelf and the bin that `background` shows over the floor, with their depths in
    /// `background_depth`.
    fixtures: Option<(Vec<Cuboid>, Cuboid)>,
    background: Vec<u8>,
    background_depth: Vec<f32>,
    rgb: Vec<u8>,
    /// 1 / depth per pixel, 0 where nothing is drawn: larger is nearer.
    inv_depth: Vec<f32>,
    /// Per row, the columns drawn over the background since it was last copied in: the
    /// arm and the items cover a fraction of the image, and only that is copied back.
    dirty: Vec<Range<usize>>,
    /// The spheres drawn this frame (optical frame): URDF descriptions round their cylinders
    /// with spheres, where the capsules' own ends are too, and each is drawn once.
    spheres: Vec<(Vector3<f64>, f64)>,
}

impl Renderer {
    /// A renderer for `eye` of `camera`.
    pub(crate) fn new(camera: &StereoCamera, eye: Eye) -> Self {
        let mut eye_to_base = isometry(&camera.pose);
        if eye == Eye::Right {
            eye_to_base *= Translation3::new(camera.baseline_m, 0.0, 0.0);
        }
        let to_eye = eye_to_base.inverse();
        let light = (to_eye.rotation * Vector3::from(LIGHT).normalize()).cast::<f32>();
        let (width, height) = (camera.width as usize, camera.height as usize);
        let mut renderer = Self {
            width,
            height,
            fx: camera.fx as f32,
            fy: camera.fy as f32,
            cx: camera.cx as f32,
            cy: camera.cy as f32,
            to_eye,
            light,
            floor: vec![0; width * height * 3],
            fixtures: None,
            background: vec![0; width * height * 3],
            background_depth: vec![0.0; width * height],
            rgb: vec![0; width * height * 3],
            inv_depth: vec![0.0; width * height],
            dirty: vec![0..0; height],
            spheres: Vec::new(),
        };
        renderer.draw_floor(camera, &eye_to_base);
        renderer
    }

    /// The scene with the arm's bodies, as RGB8 rows top to bottom.
    pub(crate) fn render(&mut self, scene: &Scene, arm: &[(usize, Solid)]) -> &[u8] {
        let unchanged = matches!(&self.fixtures,
            Some((shelf, bin)) if *shelf == scene.shelf && *bin == scene.bin);
        if unchanged {
            self.restore_background();
        } else {
            self.draw_fixtures(&scene.shelf, &scene.bin);
        }
        self.spheres.clear();
        for item in &scene.goals {
            let half = item.size.map(|s| 0.5 * s);
            self.cuboid(&isometry(&item.pose), half, item_colour(item.id), false);
        }
        for (_, solid) in arm {
            self.solid(solid, ARM);
        }
        &self.rgb
    }

    fn draw_fixtures(&mut self, shelf: &[Cuboid], bin: &Cuboid) {
        self.rgb.copy_from_slice(&self.floor);
        self.inv_depth.fill(0.0);
        let at = |c: &Cuboid| Isometry3::translation(c.center[0], c.center[1], c.center[2]);
        for board in shelf {
            self.cuboid(&at(board), board.half_extents, WOOD, false);
        }
        self.cuboid(&at(bin), bin.half_extents, BIN, true);
        self.background.copy_from_slice(&self.rgb);
        self.background_depth.copy_from_slice(&self.inv_depth);
        self.dirty.fill(0..0);
        self.fixtures = Some((shelf.to_vec(), *bin));
    }

    fn restore_background(&mut self) {
        for (row, cols) in self.dirty.iter_mut().enumerate() {
            let (start, end) = (row * self.width + cols.start, row * self.width + cols.end);
            self.rgb[3 * start..3 * end].copy_from_slice(&self.background[3 * start..3 * end]);
            self.inv_depth[start..end].copy_from_slice(&self.background_depth[start..end]);
            *cols = 0..0;
        }
    }

    /// The floor (z = 0), a checkerboard, and above the horizon the sky: each pixel's ray
    /// from the eye is followed to the floor.
    fn draw_floor(&mut self, camera: &StereoCamera, eye_to_base: &Isometry3<f64>) {
        let origin = eye_to_base.translation.vector;
        for row in 0..self.height {
            for col in 0..self.width {
                let ray = eye_to_base.rotation
                    * Vector3::new(
                        (col as f64 + 0.5 - camera.cx) / camera.fx,
                        (row as f64 + 0.5 - camera.cy) / camera.fy,
                        1.0,
                    );
                let t = -origin.z / ray.z;
                let colour = if t > 0.0 && t.is_finite() {
                    let hit = origin + ray * t;
                    let tile = (hit.x / TILE_M).floor() + (hit.y / TILE_M).floor();
                    FLOOR[usize::from(tile.rem_euclid(2.0) >= 1.0)]
                } else {
                    SKY
                };
                let i = 3 * (row * self.width + col);
                self.floor[i..i + 3].copy_from_slice(&colour);
            }
        }
    }

    fn solid(&mut self, solid: &Solid, colour: [u8; 3]) {
        let pose = self.to_eye * solid.pose;
        match solid.shape {
            Shape::Sphere { radius } => self.sphere(&pose.translation.vector, radius, colour),
            Shape::Capsule {
                radius,
                half_length,
            } => {
                let axis = pose.rotation * Vector3::z() * half_length;
                let centre = pose.translation.vector;
                self.cylinder(&(centre - axis), &(centre + axis), radius, colour);
                self.sphere(&(centre - axis), radius, colour);
                self.sphere(&(centre + axis), radius, colour);
            }
            Shape::Box { half } => self.optical_box(&pose, half, colour, false),
        }
    }

    /// A box at `pose` in the base frame; `open_top` leaves out its top face and shows the
    /// inside through it, as of the bin.
    fn cuboid(&mut self, pose: &Isometry3<f64>, half: [f64; 3], colour: [u8; 3], open_top: bool) {
        self.optical_box(&(self.to_eye * pose), half, colour, open_top);
    }

    /// A box at `pose` in the optical frame.
    fn optical_box(&mut self, pose: &Isometry3<f64>, half: [f64; 3], colour: [u8; 3], open: bool) {
        let corner = |sx: f64, sy: f64, sz: f64| {
            (pose * Point3::new(sx * half[0], sy * half[1], sz * half[2]))
                .coords
                .cast::<f32>()
        };
        for axis in 0..3 {
            for sign in [-1.0, 1.0] {
                if open && axis == 2 && sign > 0.0 {
                    continue;
                }
                // The face's four corners in order around it: the other two axes' signs.
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let quad = [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)].map(|(a, b)| {
                    let mut s = [0.0; 3];
                    s[axis] = sign;
                    s[u] = a;
                    s[v] = b;
                    corner(s[0], s[1], s[2])
                });
                let mut local = Vector3::zeros();
                local[axis] = sign;
                let mut normal = (pose.rotation * local).cast::<f32>();
                let centre = 0.25 * (quad[0] + quad[1] + quad[2] + quad[3]);
                if normal.dot(&centre) >= 0.0 {
                    // Facing away: hidden behind the box's other faces, unless the box is
                    // open and this is the inside of its far wall.
                    if !open {
                        continue;
                    }
                    normal = -normal;
                }
                let shade = lambert(&normal, &self.light);
                self.polygon(&quad.map(|p| Vertex { p, shade }), colour);
            }
        }
    }

    /// The side of a cylinder from `a` to `b` (optical frame), shaded smoothly around it.
    fn cylinder(&mut self, a: &Vector3<f64>, b: &Vector3<f64>, radius: f64, colour: [u8; 3]) {
        let Some(axis) = (b - a).try_normalize(1e-12) else {
            return;
        };
        let helper = if axis.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let u = axis.cross(&helper).normalize();
        let w = axis.cross(&u);
        let radial = |k: usize| {
            let angle = std::f64::consts::TAU * k as f64 / CYLINDER_SIDES as f64;
            (u * angle.cos() + w * angle.sin()).cast::<f32>()
        };
        let (a, b, r) = (a.cast::<f32>(), b.cast::<f32>(), radius as f32);
        for k in 0..CYLINDER_SIDES {
            let (n0, n1) = (radial(k), radial(k + 1));
            let centre = 0.5 * (a + b) + (n0 + n1) * (0.5 * r);
            if (n0 + n1).dot(&centre) >= 0.0 {
                continue;
            }
            let (s0, s1) = (lambert(&n0, &self.light), lambert(&n1, &self.light));
            let quad = [
                Vertex {
                    p: a + n0 * r,
                    shade: s0,
                },
                Vertex {
                    p: a + n1 * r,
                    shade: s1,
                },
                Vertex {
                    p: b + n1 * r,
                    shade: s1,
                },
                Vertex {
                    p: b + n0 * r,
                    shade: s0,
                },
            ];
            self.polygon(&quad, colour);
        }
    }

    /// A sphere about `centre` (optical frame) as a disc on the image, with the depth and
    /// shading of the sphere's surface at each pixel. The outline is taken to be the circle
    /// of radius f·r/z, as it is for a sphere small against its distance.
    fn sphere(&mut self, centre: &Vector3<f64>, radius: f64, colour: [u8; 3]) {
        let drawn = |&(c, r): &(Vector3<f64>, f64)| (c - centre).norm() < 1e-9 && r >= radius;
        if self.spheres.iter().any(drawn) {
            return;
        }
        self.spheres.push((*centre, radius));
        let c = centre.cast::<f32>();
        let r = radius as f32;
        if (c.z - r).is_nan() || c.z - r < NEAR_M {
            return;
        }
        let (u, v) = (self.fx * c.x / c.z + self.cx, self.fy * c.y / c.z + self.cy);
        let (rx, ry) = (self.fx * r / c.z, self.fy * r / c.z);
        let colour = colour.map(f32::from);
        let light = self.light;
        let nearest = 1.0 / (c.z - r);
        for row in span(v - ry, v + ry, self.height) {
            let dy = (row as f32 + 0.5 - v) / ry;
            let rest = 1.0 - dy * dy;
            if rest <= 0.0 {
                continue;
            }
            let half = rx * rest.sqrt();
            let cols = span(u - half, u + half, self.width);
            let x0 = cols.start as f32 + 0.5 - u;
            let (depth, rgb) = self.row(row, cols);
            for (k, (d, pixel)) in depth.iter_mut().zip(rgb.chunks_exact_mut(3)).enumerate() {
                if *d >= nearest {
                    continue;
                }
                let dx = (x0 + k as f32) / rx;
                let nz = (1.0 - (dx * dx + dy * dy).min(1.0)).sqrt();
                let inv_z = 1.0 / (c.z - r * nz);
                if inv_z > *d {
                    *d = inv_z;
                    paint(pixel, &colour, lambert(&Vector3::new(dx, dy, -nz), &light));
                }
            }
        }
    }

    /// A convex planar polygon (optical frame) with at most four corners, cut at the near
    /// plane, drawn as a fan of triangles.
    fn polygon(&mut self, corners: &[Vertex; 4], colour: [u8; 3]) {
        // Cutting a convex polygon by a plane adds at most one corner.
        let mut clipped = [corners[0]; 5];
        let mut n = 0;
        for (i, a) in corners.iter().enumerate() {
            let b = &corners[(i + 1) % corners.len()];
            let (a_in, b_in) = (a.p.z >= NEAR_M, b.p.z >= NEAR_M);
            if a_in {
                clipped[n] = *a;
                n += 1;
            }
            if a_in != b_in {
                let t = (NEAR_M - a.p.z) / (b.p.z - a.p.z);
                clipped[n] = Vertex {
                    p: a.p + (b.p - a.p) * t,
                    shade: a.shade + (b.shade - a.shade) * t,
                };
                n += 1;
            }
        }
        if n < 3 {
            return;
        }
        let screen = clipped.map(|v| Screen {
            x: self.fx * v.p.x / v.p.z + self.cx,
            y: self.fy * v.p.y / v.p.z + self.cy,
            inv_z: 1.0 / v.p.z,
            shade: v.shade,
        });
        let colour = colour.map(f32::from);
        for k in 1..n - 1 {
            self.triangle(&screen[0], &screen[k], &screen[k + 1], &colour);
        }
    }

    /// Fills the pixels whose centres lie in the triangle and are nearer than what is there.
    fn triangle(&mut self, a: &Screen, b: &Screen, c: &Screen, colour: &[f32; 3]) {
        let area = (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
        if area.is_nan() || area.abs() <= 1e-9 {
            return;
        }
        let inv_area = 1.0 / area;
        let edges = [
            Edge::new(b, c, inv_area),
            Edge::new(c, a, inv_area),
            Edge::new(a, b, inv_area),
        ];
        let inv_z = Plane::new(&edges, [a.inv_z, b.inv_z, c.inv_z]);
        let shade = Plane::new(&edges, [a.shade, b.shade, c.shade]);
        let (left, right) = (a.x.min(b.x).min(c.x), a.x.max(b.x).max(c.x));
        let rows = span(a.y.min(b.y).min(c.y), a.y.max(b.y).max(c.y), self.height);
        'rows: for row in rows {
            let y = row as f32 + 0.5;
            // Each weight is linear along the row: non-negative on one side of where it is 0.
            let (mut lo, mut hi) = (left, right);
            for e in &edges {
                let w0 = e.at(0.0, y);
                if e.step_x > 0.0 {
                    lo = lo.max(-w0 / e.step_x);
                } else if e.step_x < 0.0 {
                    hi = hi.min(-w0 / e.step_x);
                } else if w0 < 0.0 {
                    continue 'rows;
                }
            }
            let cols = span(lo, hi, self.width);
            let x0 = cols.start as f32 + 0.5;
            let (mut z, mut s) = (inv_z.at(x0, y), shade.at(x0, y));
            let (depth, rgb) = self.row(row, cols);
            for (d, pixel) in depth.iter_mut().zip(rgb.chunks_exact_mut(3)) {
                if z > *d {
                    *d = z;
                    paint(pixel, colour, s);
                }
                z += inv_z.dx;
                s += shade.dx;
            }
        }
    }

    /// The depths and RGB pixels of `cols` in `row`, to draw on.
    fn row(&mut self, row: usize, cols: Range<usize>) -> (&mut [f32], &mut [u8]) {
        let dirty = &mut self.dirty[row];
        if dirty.start == dirty.end {
            *dirty = cols.clone();
        } else if cols.start < cols.end {
            *dirty = dirty.start.min(cols.start)..dirty.end.max(cols.end);
        }
        let (start, end) = (row * self.width + cols.start, row * self.width + cols.end);
        (
            &mut self.inv_depth[start..end],
            &mut self.rgb[3 * start..3 * end],
        )
    }
}

/// The pixels whose centres lie between `lo` and `hi`, within `0..len`.
fn span(lo: f32, hi: f32, len: usize) -> Range<usize> {
    // Float-to-int casts saturate (NaN to 0), so any span off the image comes out empty.
    let start = ((lo - 0.5).ceil().max(0.0) as usize).min(len);
    let end = ((hi - 0.5).floor() + 1.0).max(0.0) as usize;
    start..end.min(len).max(start)
}

/// Brightness of a surface with outward unit `normal` lit from `light`.
fn lambert(normal: &Vector3<f32>, light: &Vector3<f32>) -> f32 {
    AMBIENT + DIFFUSE * normal.dot(light).max(0.0)
}

fn paint(pixel: &mut [u8], colour: &[f32; 3], shade: f32) {
    for (p, c) in pixel.iter_mut().zip(colour) {
        // Saturates, so rounding past 255 or below 0 stays in range.
        *p = (c * shade) as u8;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::world::{World, default_camera};
    use atmas_proto::camera;

    #[test]
    fn the_renderer_sees_through_the_shared_projection() {
        let cam = default_camera();
        for eye in [Eye::Left, Eye::Right] {
            let renderer = Renderer::new(&cam, eye);
            for p in [[0.62, 0.22, 0.38], [0.4, -0.5, 0.1], [1.0, 0.3, 0.0]] {
                let ours = renderer.to_eye * Point3::from(p);
                let shared = camera::to_optical(&cam, eye, p);
                assert!(
                    (ours.coords - Vector3::from(shared)).norm() < 1e-12,
                    "{eye:?} {p:?}"
                );
            }
        }
    }

    fn pixel_at(rgb: &[u8], cam: &StereoCamera, point: [f64; 3]) -> [u8; 3] {
        let [u, v] = camera::project(cam, Eye::Left, point).expect("in front");
        let i = 3 * (v as usize * cam.width as usize + u as usize);
        [rgb[i], rgb[i + 1], rgb[i + 2]]
    }

    /// Whether `pixel` is `colour` under some shading.
    fn shade_of(pixel: [u8; 3], colour: [u8; 3]) -> bool {
        let s = f32::from(pixel[0]) / f32::from(colour[0]);
        (0..3).all(|i| (f32::from(pixel[i]) - s * f32::from(colour[i])).abs() <= 2.0)
    }

    #[test]
    fn the_shelf_is_redrawn_when_it_changes() {
        let cam = default_camera();
        let mut scene = World::shelf("r1").scene();
        let items = std::mem::take(&mut scene.goals);
        let board_front = [0.545, 0.1, 0.31];
        let mut renderer = Renderer::new(&cam, Eye::Left);
        let rgb = renderer.render(&scene, &[]).to_vec();
        assert!(shade_of(pixel_at(&rgb, &cam, board_front), WOOD));

        scene.shelf.clear();
        scene.goals = items;
        let rgb = renderer.render(&scene, &[]).to_vec();
        let bare = pixel_at(&rgb, &cam, board_front);
        assert!(FLOOR.contains(&bare), "{bare:?}");
        let the_box = pixel_at(&rgb, &cam, scene.goals[0].pose.position);
        assert!(shade_of(the_box, item_colour(1)), "{the_box:?}");
    }

    #[test]
    fn an_item_in_the_bin_shows_through_its_open_top() {
        let cam = default_camera();
        let mut scene = World::shelf("r1").scene();
        let bin = scene.bin;
        let can = &mut scene.goals[2];
        can.pose.position = [bin.center[0], bin.center[1], 0.5 * can.size[2]];
        let top = [bin.center[0], bin.center[1], can.size[2]];
        let mut renderer = Renderer::new(&cam, Eye::Left);
        let rgb = renderer.render(&scene, &[]).to_vec();
        let pixel = pixel_at(&rgb, &cam, top);
        assert!(shade_of(pixel, item_colour(3)), "{pixel:?}");
        // Beside the can, the bin's floor.
        let floor = [bin.center[0], bin.center[1] + 0.07, 0.001];
        assert!(shade_of(pixel_at(&rgb, &cam, floor), BIN));
    }

    #[test]
    fn a_frame_keeps_nothing_of_the_one_before() {
        let cam = default_camera();
        let scene = World::shelf("r1").scene();
        let panda = crate::Chain::panda("panda_tcp").expect("shipped Panda");
        let mut arm = Vec::new();
        panda
            .bodies(&panda.mid_range(), &mut arm)
            .expect("7 joints");
        let mut moved = scene.clone();
        moved.goals[1].pose.position[2] += 0.2;

        let mut used = Renderer::new(&cam, Eye::Right);
        used.render(&moved, &arm);
        let again = used.render(&scene, &[]).to_vec();
        let fresh = Renderer::new(&cam, Eye::Right).render(&scene, &[]).to_vec();
        assert!(again == fresh);
    }

    #[test]
    fn spans_stay_within_the_image() {
        assert_eq!(span(-50.0, -10.0, 640), 0..0);
        assert_eq!(span(700.0, 800.0, 640), 640..640);
        assert_eq!(span(f32::NAN, f32::NAN, 640), 0..0);
        assert_eq!(span(-5.0, 1000.0, 640), 0..640);
        // Pixel 3's centre is 3.5: inside [3.5, 3.5], outside [3.6, 4.4].
        assert_eq!(span(3.5, 3.5, 640), 3..4);
        assert!(span(3.6, 4.4, 640).is_empty());
    }
}
