"""The members :class:`dem.Simulation` kept from earlier releases, for one release: the particle and wall members
(``sim.add_particle``, ``sim.positions``, ``sim.add_wall``, ``sim.wall_points``, ...) as thin delegates to
``sim.particles`` (:class:`dem.particles.ParticleSet`) and ``sim.walls`` (:class:`dem.wallset.WallSet`), and the
private names tests and scripts of earlier releases read (``sim._engine``, ``sim._p``, ...) as views of
``sim.state``. Delete this module (and the base class of :class:`dem.Simulation`) when the release is over.
"""

__all__ = ["SimulationAliases"]


def _alias(collection, name, method=False):
    """A Simulation member delegating to ``sim.<collection>.<name>`` (the older spelling, kept for one release)."""
    owner = "dem.particles.ParticleSet" if collection == "particles" else "dem.wallset.WallSet"
    role = "meth" if method else "attr"
    doc = f"Alias of ``sim.{collection}.{name}`` (:{role}:`{owner}.{name}`), kept for one release."
    if method:
        def call(self, *args, **kwargs):
            return getattr(getattr(self.state, collection), name)(*args, **kwargs)
        call.__name__ = name
        call.__doc__ = doc
        return call
    return property(lambda self: getattr(getattr(self.state, collection), name), doc=doc)


class SimulationAliases:
    """Base of :class:`dem.Simulation` holding its older spellings (see the module docstring); every member reads
    ``self.state``."""

    # the particle and wall members of earlier releases: thin delegates to sim.particles / sim.walls
    n_particles = property(lambda self: len(self.state.particles), doc="int: number of particles (built and "
                                                                         "pending); ``len(sim.particles)``.")
    add_particle = _alias("particles", "add", method=True)
    add_particles = _alias("particles", "add_many", method=True)
    set_velocities = _alias("particles", "set_velocities", method=True)
    positions = _alias("particles", "positions")
    velocities = _alias("particles", "velocities")
    angular_velocities = _alias("particles", "angular_velocities")
    angular_momenta = _alias("particles", "angular_momenta")
    quaternions = _alias("particles", "quaternions")
    principal_quaternions = _alias("particles", "principal_quaternions")
    geometric_centres = _alias("particles", "geometric_centres")
    shapes = _alias("particles", "shapes")
    masses = _alias("particles", "masses")
    principal_moments = _alias("particles", "principal_moments")
    bounding_radii = _alias("particles", "bounding_radii")
    material_indices = _alias("particles", "material_indices")
    is_sphere = _alias("particles", "is_sphere")
    forces = _alias("particles", "forces")
    torques = _alias("particles", "torques")
    add_wall = _alias("walls", "add_plane", method=True)
    add_box = _alias("walls", "add_box", method=True)
    add_mesh = _alias("walls", "add_mesh", method=True)
    set_wall_motion = _alias("walls", "set_motion", method=True)
    set_wall_velocity = _alias("walls", "set_velocity", method=True)
    set_mesh_velocity = _alias("walls", "set_mesh_velocity", method=True)
    n_walls = _alias("walls", "n_planes")
    wall_points = _alias("walls", "points")
    wall_normals = _alias("walls", "normals")
    wall_forces = _alias("walls", "forces")
    mesh_forces = _alias("walls", "mesh_forces")

    # the private names of earlier releases (tests and scripts read them; the library does not): views of the state
    @property
    def _engine(self):
        return self.state.current_engine

    def _ensure_engine(self):
        return self.state.build()

    def _arr(self, key):
        return self.state.build().arrays[key]

    def _config(self):
        return self.state.config()

    @property
    def _p(self):
        return self.state.particles.arrays

    @property
    def _new(self):
        return self.state.particles.pending

    @property
    def _planes(self):
        return self.state.walls.planes

    @property
    def _tris(self):
        return self.state.walls.tris

    @property
    def _materials(self):
        return self.state.materials

    @property
    def _upd(self):
        return self.state.updater_table

    @property
    def _cell(self):
        return self.state.cell

    @property
    def _boxes(self):
        return self.state.walls.box_indices

    @property
    def _mesh_ranges(self):
        return self.state.walls.mesh_ranges

    @property
    def _dirty(self):
        return not self.state.is_current

    @_dirty.setter
    def _dirty(self, value):
        if value:
            self.state.invalidate()

    @property
    def _cell_strain(self):
        return self.state.cell_deforming

    @_cell_strain.setter
    def _cell_strain(self, value):
        if value:
            self.state.mark_cell_deforming()

    @property
    def _driven_by(self):
        return self.state.walls.drivers

    def _material_index(self, material, wall=False):
        return self.state.material_index(material, wall=wall)

    def _resolve_wall(self, wall):
        return self.state.walls.resolve(wall)

    def _box_of(self, i):
        return self.state.walls.box_of(i)

    def _area_walls(self, i):
        return self.state.walls.face_walls(i)
