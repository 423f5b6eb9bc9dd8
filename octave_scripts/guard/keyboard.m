function keyboard(varargin)
% KEYBOARD  thoraxmesh guard: turn a debug prompt into an error.
%
% Some EIDORS functions (find_electrode_bdy) call KEYBOARD on models they cannot handle.
% Run non-interactively (octave-cli, oct2py) the prompt waits for input forever, or spins
% on end-of-file. thoraxmesh puts this folder on the path so that the prompt becomes an
% error with identifier 'thoraxmesh:keyboard' instead.
%
% Part of thoraxmesh (GPL-3.0-or-later).
  error('thoraxmesh:keyboard', ...
        ['EIDORS stopped at a keyboard prompt (usually: an electrode whose nodes are not ' ...
         'whole boundary faces)']);
end
